//! The four trackers of Table 1, all driven through the step (`filter::step_avoiding`).
//!
//! - `none`: every frame seen whole, the raw least-squares fit.
//! - `heuristics`: every frame seen whole; the output units are scaled down with distance from
//!   the last position before the fit (a Gaussian weight of [`HEURISTIC_SPREAD`] units), and a
//!   new estimate more than half the output width ([`MAX_JUMP`] units) away on either axis is
//!   ignored (the last position is kept).
//! - `expectation`: the served model as it is: a salient circle around the last estimate (full
//!   weight in its core, fading to the background at its edge), the rest of the frame moved to
//!   the background; the saliency rule decides the next track
//!   (`Saliency::next_track`, including re-acquisition).
//! - `expectation_heuristics`: the salient circle, then the heuristics on its output; the
//!   heuristic estimate becomes the next track through the same `next_track` rule.
//!
//! The two expectation methods run one hand at a time ([`track`]: the served step) or both hands
//! at once ([`track_both`]: each region also gives up the side of the frame nearer the other
//! hand's track, `filter::Avoid`; a track is re-acquired by searching the whole frame with the
//! other hand's circle moved to the background; and two tracks that stay crossed are exchanged).
//!
//! Every tracker starts from the target's labelled position in the first frame (the paper's
//! tracker was started on the hand); the reported position is what the tracker believes after
//! the frame (for the expectation methods, the track's centre).

use super::scene::{HAND_RADIUS, SIDE};
use crate::filter::readout::fit_gaussian;
use crate::filter::{
    step, step_avoiding, Avoid, Axis, FrameError, Model, Readout, Role, Saliency, StreamState, TaskOutput, Track,
};

pub const HEURISTIC_SPREAD: f32 = 12.0;
pub const MAX_JUMP: f32 = SIDE as f32 / 2.0;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Method {
    None,
    Heuristics,
    Expectation,
    ExpectationHeuristics,
}

impl Method {
    pub const ALL: [Method; 4] = [Method::None, Method::Heuristics, Method::Expectation, Method::ExpectationHeuristics];

    pub fn name(self) -> &'static str {
        match self {
            Method::None => "none",
            Method::Heuristics => "heuristics",
            Method::Expectation => "expectation",
            Method::ExpectationHeuristics => "expectation_heuristics",
        }
    }

    fn salient(self) -> bool {
        matches!(self, Method::Expectation | Method::ExpectationHeuristics)
    }

    fn heuristic(self) -> bool {
        matches!(self, Method::Heuristics | Method::ExpectationHeuristics)
    }
}

/// One frame's estimate and how the tracker saw it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    pub x: f32,
    pub y: f32,
    /// The worse axis's fit error.
    pub fit_error: f32,
    /// Radius of the salient circle this frame was seen through (`None`: the whole frame).
    pub radius: Option<f32>,
}

fn saliency_of(model: &Model) -> Option<&Saliency> {
    match &model.role {
        Role::Saliency(s) => Some(s),
        _ => None,
    }
}

/// One tracker's place in a sequence: the stream state it steps with and the position it reports.
#[derive(Clone, Debug)]
struct Tracker<'a> {
    model: &'a Model,
    saliency: Option<Saliency>,
    axes: &'a [Axis],
    method: Method,
    state: StreamState,
    last: (f32, f32),
    /// The last frame's network output through the salient region: (x, y, weakest peak).
    local: Option<(f32, f32, f32)>,
    /// Where the exclusion search found a candidate, and on how many frames in a row.
    candidate: Option<(f32, f32, u32)>,
}

impl<'a> Tracker<'a> {
    /// Units are read as pixels, so the model must have a 48-unit-per-48-pixel readout (the hand
    /// model does).
    fn new(model: &'a Model, method: Method, start: (f32, f32)) -> Self {
        let saliency = saliency_of(model).copied();
        let axes: &[Axis] = match model.task.as_ref().map(|t| &t.readout) {
            Some(Readout::Gaussian { axes }) => axes,
            _ => &[],
        };
        let track = saliency.filter(|_| method.salient()).map(|s| Track { x: start.0, y: start.1, radius: s.radius });
        Tracker {
            model,
            saliency,
            axes,
            method,
            state: StreamState { basis: None, track },
            last: start,
            local: None,
            candidate: None,
        }
    }

    /// One frame, the salient region giving up the side of `avoid` if given.
    fn step(&mut self, frame: &[f32], avoid: Option<&Avoid>) -> Result<Estimate, FrameError> {
        let method = self.method;
        let input_state = if method.salient() { self.state.clone() } else { StreamState::default() };
        let radius = input_state.track.map(|t| t.radius);
        let stepped = step_avoiding(self.model, &input_state, frame, avoid)?;
        let TaskOutput::Position { values, fit_errors, units } = stepped.result.output else {
            return Ok(Estimate { x: self.last.0, y: self.last.1, fit_error: f32::INFINITY, radius });
        };
        // The re-acquisition rule judges the network's own output, before any weighting.
        let fit_error = fit_errors.iter().copied().fold(0.0, f32::max);
        let peak = Saliency::weakest_peak(&units, self.axes);
        let last = self.last;
        let mut position = (values.first().copied().unwrap_or(last.0), values.get(1).copied().unwrap_or(last.1));
        self.local = Some((position.0, position.1, peak));
        if method.heuristic() {
            let (x, y) = heuristic_fit(&units, last);
            position = if (x - last.0).abs() > MAX_JUMP || (y - last.1).abs() > MAX_JUMP { last } else { (x, y) };
        }
        self.state = match (method, self.saliency) {
            (Method::ExpectationHeuristics, Some(s)) => {
                StreamState { basis: None, track: Some(s.next_track(self.state.track.as_ref(), position.0, position.1, peak)) }
            }
            _ => stepped.state,
        };
        if let Some(t) = self.state.track.filter(|_| method.salient()) {
            position = (t.x, t.y);
        }
        self.last = position;
        Ok(Estimate { x: position.0, y: position.1, fit_error, radius })
    }

    /// Re-acquisition by exclusion, after this frame's step: the whole frame with `other`'s
    /// circle moved to the background ([`exclusion_search`]). The track jumps to what it finds
    /// when that is a well-fitted blob (fit error below [`EXCLUSION_FIT`]) with a stronger output
    /// peak than this frame's salient-region output, more than a hand width from both that output
    /// and the other track, found at the same place (within [`SAME_BLOB`]) on
    /// [`EXCLUSION_FRAMES`] frames in a row. Returns the new position when it jumps.
    fn search(&mut self, frame: &[f32], other: &Track) -> Result<Option<(f32, f32)>, FrameError> {
        let (Some(saliency), Some((lx, ly, local_peak)), true) = (self.saliency, self.local, self.method.salient()) else {
            return Ok(None);
        };
        let found = exclusion_search(self.model, &saliency, self.axes, frame, other)?;
        let apart = |(x, y): (f32, f32), (u, v): (f32, f32)| (x - u).hypot(y - v) > HAND_WIDTH;
        let candidate = found.filter(|f| {
            f.fit_error < EXCLUSION_FIT
                && f.peak > local_peak
                && apart((f.x, f.y), (lx, ly))
                && apart((f.x, f.y), (other.x, other.y))
        });
        self.candidate = candidate.map(|f| match self.candidate {
            Some((x, y, n)) if (f.x - x).hypot(f.y - y) < SAME_BLOB => (f.x, f.y, n + 1),
            _ => (f.x, f.y, 1),
        });
        match self.candidate {
            Some((x, y, n)) if n >= EXCLUSION_FRAMES => {
                self.candidate = None;
                self.state.track = Some(Track { x, y, radius: saliency.radius });
                self.last = (x, y);
                Ok(Some((x, y)))
            }
            _ => Ok(None),
        }
    }
}

/// A network's estimate over a whole frame: position, weaker axis's output peak, worse axis's
/// fit error.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sighting {
    pub x: f32,
    pub y: f32,
    pub peak: f32,
    pub fit_error: f32,
}

/// What `model` finds in the whole `frame` once `other`'s plain circle (the model's own at its
/// base radius, graded as the salient region is) is moved to the background: the other hand is
/// gone, so the network sees only its target besides the head, body and clutter. `None` without
/// a two-axis position readout.
pub fn exclusion_search(
    model: &Model,
    saliency: &Saliency,
    axes: &[Axis],
    frame: &[f32],
    other: &Track,
) -> Result<Option<Sighting>, FrameError> {
    // Only the circle's bounding box changes.
    let circle = saliency.region(model.shape, &Track { radius: saliency.radius, ..*other }, None);
    let (window, width) = (&circle.window, circle.window.cols.len());
    let mut excluded = frame.to_vec();
    if width > 0 {
        for (row, weights) in window.rows.clone().zip(circle.weights.chunks_exact(width)) {
            let first = row * window.width + window.cols.start;
            let (xs, bs) = (&mut excluded[first..first + width], &model.background[first..first + width]);
            xs.iter_mut().zip(bs).zip(weights).for_each(|((x, &b), &m)| *x += m * (b - *x));
        }
    }
    let stepped = step(model, &StreamState::default(), &excluded)?;
    Ok(match stepped.result.output {
        TaskOutput::Position { values, fit_errors, units } if values.len() == 2 => Some(Sighting {
            x: values[0],
            y: values[1],
            peak: Saliency::weakest_peak(&units, axes),
            fit_error: fit_errors.iter().copied().fold(0.0, f32::max),
        }),
        _ => None,
    })
}

/// Tracks one sequence with `method`, starting at `start`.
pub fn track(model: &Model, method: Method, frames: &[Vec<f32>], start: (f32, f32)) -> Result<Vec<Estimate>, FrameError> {
    let mut tracker = Tracker::new(model, method, start);
    frames.iter().map(|frame| tracker.step(frame, None)).collect()
}

/// Width in pixels of the ramp across the bisector between two tracks (chosen on development
/// seeds 11..30 among 0, 0.5, 1 and 2: flat within a point).
pub const EXCLUSION_EDGE: f32 = 1.0;
/// Two tracks closer than this (pixels) are on the same blob, so one of them is wrong and
/// splitting the blob between them would push the right one off: both then see their plain
/// circles. The hands' centres are never this close (they steer apart below 14 px and a hand is
/// 7 px across). Chosen on development seeds 11..30 among 3 to 8, confirmed on 60..89 and 31..50.
pub const SAME_BLOB: f32 = 4.0;
/// A hand's width (pixels): an exclusion find nearer than this to the track's own output or to
/// the other track is not somewhere else.
const HAND_WIDTH: f32 = 2.0 * HAND_RADIUS;
/// An exclusion find counts only below this fit error (about the 98th percentile of the fit error
/// with the circle on the target; a find on no hand mostly fits worse: median 0.19 against 0.07
/// on development seeds 11..30). Chosen on development seeds 11..30 and 60..89 among 0.06–0.2.
pub const EXCLUSION_FIT: f32 = 0.1;
/// Frames in a row the exclusion search must find the same blob before the track jumps to it (on
/// one frame it jumped too often onto passing clutter; chosen among 1–6 on development seeds
/// 11..30 and 60..89, 3 within a point).
pub const EXCLUSION_FRAMES: u32 = 2;
/// Two tracks crossed (the left hand's track right of the right hand's) by more than this many
/// pixels for [`CROSSED_FRAMES`] frames in a row have swapped hands, and are exchanged: real
/// crossings that deep never lasted 20 frames in the generator's test scenes (on development seeds
/// 11..30 and 60..89, 8 of 45 000 frames lie beyond the 20th frame of such a crossing), while
/// swapped tracks stay crossed for as long as the hands are uncrossed. Other depth : duration
/// pairs (8 : 30, 12 : 10, 16 : 5, 16 : 10, 20 : 5) were within half a point on those seeds.
pub const CROSSED_BY: f32 = 12.0;
/// See [`CROSSED_BY`].
pub const CROSSED_FRAMES: usize = 20;

/// Tracks both hands of one sequence at once with `method` (the joint a-priori expectation: each
/// hand is near where *it* was, so each track's salient region gives up the part of the frame
/// nearer the other track, unless the two tracks are within [`SAME_BLOB`]). Two rules bring a
/// lost track back: after each frame's step each track also searches the whole frame with the
/// other track's circle moved to the background and may jump to what it finds
/// (`Tracker::search`, [`exclusion_search`]), and before each frame two tracks crossed by more
/// than [`CROSSED_BY`] for [`CROSSED_FRAMES`] frames are exchanged (the hands are mostly on
/// their own sides). `models[0]` and `starts[0]` are the left hand's, `[1]` the right's. With a
/// method without a salient region, the same as [`track`] per hand.
pub fn track_both(
    models: [&Model; 2],
    method: Method,
    frames: &[Vec<f32>],
    starts: [(f32, f32); 2],
) -> Result<[Vec<Estimate>; 2], FrameError> {
    let mut trackers = [Tracker::new(models[0], method, starts[0]), Tracker::new(models[1], method, starts[1])];
    let mut out = [Vec::with_capacity(frames.len()), Vec::with_capacity(frames.len())];
    let mut crossed = 0;
    for frame in frames {
        crossed = if tracks_crossed(trackers[0].state.track, trackers[1].state.track) { crossed + 1 } else { 0 };
        if crossed >= CROSSED_FRAMES {
            exchange(&mut trackers);
            crossed = 0;
        }
        // Both from the tracks before this frame, so neither hand goes first.
        let before = [trackers[0].state.track, trackers[1].state.track];
        let avoid = avoidances(before[0], before[1]);
        for (k, (tracker, estimates)) in trackers.iter_mut().zip(&mut out).enumerate() {
            let mut estimate = tracker.step(frame, avoid[k].as_ref())?;
            if let Some(other) = before[1 - k] {
                if let Some((x, y)) = tracker.search(frame, &other)? {
                    (estimate.x, estimate.y) = (x, y);
                }
            }
            estimates.push(estimate);
        }
    }
    Ok(out)
}

/// Whether the left hand's track `left` lies more than [`CROSSED_BY`] right of `right`'s.
pub fn tracks_crossed(left: Option<Track>, right: Option<Track>) -> bool {
    matches!((left, right), (Some(l), Some(r)) if l.x - r.x > CROSSED_BY)
}

/// Each tracker takes the other's track (and last position); pending exclusion finds are dropped.
fn exchange(trackers: &mut [Tracker; 2]) {
    let [a, b] = trackers;
    std::mem::swap(&mut a.state.track, &mut b.state.track);
    std::mem::swap(&mut a.last, &mut b.last);
    a.candidate = None;
    b.candidate = None;
}

/// What each of two tracks' regions gives up: the other's side, unless they are on one blob.
pub fn avoidances(a: Option<Track>, b: Option<Track>) -> [Option<Avoid>; 2] {
    match (a, b) {
        (Some(a), Some(b)) if (a.x - b.x).hypot(a.y - b.y) >= SAME_BLOB => {
            let avoid = |t: Track| Some(Avoid { x: t.x, y: t.y, edge: EXCLUSION_EDGE });
            [avoid(b), avoid(a)]
        }
        _ => [None, None],
    }
}

/// The x and y units weighted down with distance from `last`, then fitted.
fn heuristic_fit(units: &[f32], last: (f32, f32)) -> (f32, f32) {
    let (xs, ys) = units.split_at(units.len() / 2);
    let weigh = |axis: &[f32], centre: f32| -> Vec<f32> {
        axis.iter()
            .enumerate()
            .map(|(i, &u)| u * (-(i as f32 - centre).powi(2) / (2.0 * HEURISTIC_SPREAD * HEURISTIC_SPREAD)).exp())
            .collect()
    };
    let (fx, fy) = (fit_gaussian(&weigh(xs, last.0)), fit_gaussian(&weigh(ys, last.1)));
    (fx.center, fy.center)
}
