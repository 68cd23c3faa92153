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
//! hand's track, `filter::Avoid`).
//!
//! Every tracker starts from the target's labelled position in the first frame (the paper's
//! tracker was started on the hand); the reported position is what the tracker believes after
//! the frame (for the expectation methods, the track's centre).

use super::scene::SIDE;
use crate::filter::readout::fit_gaussian;
use crate::filter::{step_avoiding, Avoid, Axis, FrameError, Model, Readout, Role, Saliency, StreamState, TaskOutput, Track};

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
        Tracker { model, saliency, axes, method, state: StreamState { basis: None, track }, last: start }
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

/// Tracks both hands of one sequence at once with `method` (the joint a-priori expectation: each
/// hand is near where *it* was, so each track's salient region gives up the part of the frame
/// nearer the other track, unless the two tracks are within [`SAME_BLOB`]). `models[0]` and
/// `starts[0]` are the left hand's, `[1]` the right's. With a method without a salient region,
/// the same as [`track`] per hand.
pub fn track_both(
    models: [&Model; 2],
    method: Method,
    frames: &[Vec<f32>],
    starts: [(f32, f32); 2],
) -> Result<[Vec<Estimate>; 2], FrameError> {
    let mut trackers = [Tracker::new(models[0], method, starts[0]), Tracker::new(models[1], method, starts[1])];
    let mut out = [Vec::with_capacity(frames.len()), Vec::with_capacity(frames.len())];
    for frame in frames {
        // Both from the tracks before this frame, so neither hand goes first.
        let avoid = avoidances(trackers[0].state.track, trackers[1].state.track);
        for ((tracker, estimates), avoid) in trackers.iter_mut().zip(&mut out).zip(&avoid) {
            estimates.push(tracker.step(frame, avoid.as_ref())?);
        }
    }
    Ok(out)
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
