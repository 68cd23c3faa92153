//! The four trackers of Table 1, all driven through the step (`filter::step`).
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
//! The expectation method also runs on both hands at once ([`track_both`]): the pair model
//! (`filter::Pair`, the right hand's network first), stepped through `filter::step` as the server
//! steps it. Each region gives up the side of the frame nearer the other hand's track, a track is
//! re-acquired by searching the whole frame with the other hand's circle moved to the background,
//! and two tracks that stay crossed are exchanged.
//!
//! Every tracker starts from the target's labelled position in the first frame (the paper's
//! tracker was started on the hand); the reported position is what the tracker believes after
//! the frame (for the expectation methods, the track's centre).

use super::scene::{HAND_RADIUS, SIDE};
use crate::filter::readout::fit_gaussian;
use crate::filter::{
    step, Axis, Exchange, FrameError, Model, ModelError, Pair, PairRule, PairState, Readout, Role, RoleOutput, RoleState,
    Saliency, SaliencyState, TaskOutput, Track,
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
    match model.role() {
        Role::Saliency(t) => Some(t.saliency()),
        _ => None,
    }
}

/// A one-target stream state holding `track`.
fn tracked(track: Option<Track>) -> RoleState {
    RoleState::Saliency(SaliencyState { track })
}

/// The track a one-target stream state holds.
fn track_of(state: &RoleState) -> Option<Track> {
    match state {
        RoleState::Saliency(s) => s.track,
        _ => None,
    }
}

/// Tracks one sequence with `method`, starting at `start`. Units are read as pixels, so the
/// model must have a 48-unit-per-48-pixel readout (the hand model does).
pub fn track(model: &Model, method: Method, frames: &[Vec<f32>], start: (f32, f32)) -> Result<Vec<Estimate>, FrameError> {
    let saliency = saliency_of(model).copied();
    let axes: &[Axis] = match model.task().map(|t| &t.readout) {
        Some(Readout::Gaussian { axes }) => axes,
        _ => &[],
    };
    let track = saliency.filter(|_| method.salient()).map(|s| Track { x: start.0, y: start.1, radius: s.radius });
    let mut state = tracked(track);
    let mut last = start;
    let mut out = Vec::with_capacity(frames.len());
    for frame in frames {
        let input_state = if method.salient() { state.clone() } else { RoleState::new(model) };
        let radius = track_of(&input_state).map(|t| t.radius);
        let stepped = step(model, &input_state, frame)?;
        // The re-acquisition rule judges the network's own output, before any weighting.
        let fit_error = stepped.result.output.worst_fit_error().unwrap_or(f32::INFINITY);
        let TaskOutput::Position { values, units, .. } = stepped.result.output else {
            out.push(Estimate { x: last.0, y: last.1, fit_error, radius });
            continue;
        };
        let peak = Saliency::weakest_peak(&units, axes);
        let mut position = (values.first().copied().unwrap_or(last.0), values.get(1).copied().unwrap_or(last.1));
        if method.heuristic() {
            let (x, y) = heuristic_fit(&units, last);
            position = if (x - last.0).abs() > MAX_JUMP || (y - last.1).abs() > MAX_JUMP { last } else { (x, y) };
        }
        state = match (method, saliency) {
            (Method::ExpectationHeuristics, Some(s)) => {
                tracked(Some(s.next_track(track_of(&state).as_ref(), position.0, position.1, peak)))
            }
            _ => stepped.state,
        };
        if let Some(t) = track_of(&state).filter(|_| method.salient()) {
            position = (t.x, t.y);
        }
        last = position;
        out.push(Estimate { x: position.0, y: position.1, fit_error, radius });
    }
    Ok(out)
}

/// How the served pair joins the two hands' tracks (pixels and frames), each value chosen on
/// development seeds (BENCHMARKS.md, `## Hand`):
/// - `edge` 1: the ramp across the bisector between the tracks (among 0, 0.5, 1 and 2: flat
///   within a point);
/// - `same_blob` 4: tracks this close are on one blob, so one is wrong and both see their plain
///   circles; the hands' centres are never this close (they steer apart below 14 px and a hand is
///   7 px across); among 3 to 8, confirmed on 60..89 and 31..50;
/// - `exclusion_fit` 0.1: an exclusion find counts only below this fit error (about the 98th
///   percentile with the circle on the target; a find on no hand mostly fits worse, median 0.19
///   against 0.07 on 11..30); among 0.06–0.2 on 11..30 and 60..89;
/// - `apart`, a hand's width: a find nearer than this to the track's own output or to the other
///   track is not somewhere else;
/// - `exclusion_frames` 2: on one frame it jumped too often onto passing clutter (among 1–6 on
///   11..30 and 60..89, 3 within a point);
/// - `exchange`: the left hand's track (the partner) right of the right hand's means the two may
///   have swapped hands. Each frame they are crossed adds the depth beyond 8 px, in whole pixels;
///   at 200 pixel-frames the two are exchanged; the sum restarts once they are in order. A
///   swap crossed by 28 px is exchanged after 10 frames, one of 20 px after 17, one within 8 px
///   never; real crossings are short, and are mostly shallow. Among margins 0–12 and sums
///   100–400 on 11..30 and 60..89 (flat within 0.2 points for margins 6–10 and sums 150–250),
///   confirmed on 120..149 and 31..50 (BENCHMARKS.md). The previous rule, more than 12 px for 20
///   frames in a row, waited as long for a deep crossing as for one just past 12 px
///   ([`Exchange::Frames`], what version-5 files hold). An exclusion jump that leaves the tracks
///   crossed adds half the sum, 100 (one of them found its hand on the other's side: more often
///   a swap being completed than a re-acquisition during a real crossing; among 50, 100 and 150
///   on 11..30 and 60..89, then +0.2 to +0.4 points or even on 120..149, 31..50 and 150..179);
/// - `shared`, a hand's width: when one of two tracks this close (one blob, as far as the tracks
///   tell: the other has just slid onto it, or a lost one is stuck near it) jumps to an
///   exclusion find, the find goes to the track on whose side it lies. The tracks being on one
///   blob, the body prior is the only evidence of which one the blob belongs to. Without that
///   closeness the rule would also undo correct re-acquisitions during real crossings (tried:
///   gains and losses of about 40 frames each, worse on 31..50).
///
/// Both are body priors (hands are mostly on their own side): for other scenes, restate them, or
/// set `depth` and `shared` to 0.
pub const PAIR_RULE: PairRule = PairRule {
    edge: 1.0,
    same_blob: 4.0,
    exclusion_fit: 0.1,
    apart: 2.0 * HAND_RADIUS,
    exclusion_frames: 2,
    exchange: Exchange::Depth { margin: 8.0, depth: 200, jump: 100 },
    shared: 2.0 * HAND_RADIUS,
};

/// The served pair, named `name`: the right hand's target with the left hand's as its partner,
/// joined by [`PAIR_RULE`], over the right hand's input. Both must be one-hand saliency models.
pub fn pair_model(name: &str, right: &Model, left: &Model) -> Result<Model, ModelError> {
    let (Role::Saliency(first), Role::Saliency(partner)) = (right.role(), left.role()) else {
        return Err(ModelError::Inconsistent("a pair is made of two one-target saliency models"));
    };
    let pair = Pair::new(first.clone(), partner.clone(), left.name(), PAIR_RULE)?;
    Model::new(name, right.input().clone(), Role::Pair(Box::new(pair)))
}

/// Tracks both hands of one sequence at once through the served pair step: `pair` is a
/// [`pair_model`] (right hand first), `starts` the left and right hands' first positions. Returns
/// the left and right hands' estimates (each track's centre after the frame).
pub fn track_both(pair: &Model, frames: &[Vec<f32>], starts: [(f32, f32); 2]) -> Result<[Vec<Estimate>; 2], FrameError> {
    let Role::Pair(p) = pair.role() else {
        return Ok([Vec::new(), Vec::new()]);
    };
    let track = |(x, y): (f32, f32), s: &Saliency| Some(Track { x, y, radius: s.radius });
    let mut state = PairState {
        first: track(starts[1], p.first().saliency()),
        partner: track(starts[0], p.partner().saliency()),
        ..PairState::default()
    };
    let mut out = [Vec::with_capacity(frames.len()), Vec::with_capacity(frames.len())];
    for frame in frames {
        let radii = [state.partner.map(|t| t.radius), state.first.map(|t| t.radius)];
        let stepped = step(pair, &RoleState::Pair(state), frame)?;
        let result = &stepped.result;
        let RoleOutput::Pair(joint) = &result.role else {
            return Ok([Vec::new(), Vec::new()]);
        };
        let seen = [Some((&joint.partner.output, joint.partner.track)), Some((&result.output, joint.track))];
        for (((estimates, radius), seen), start) in out.iter_mut().zip(radii).zip(seen).zip(starts) {
            let last = estimates.last().map_or(start, |e: &Estimate| (e.x, e.y));
            let (fit_error, at) = match seen.and_then(|(output, track)| output.worst_fit_error().zip(track)) {
                Some((error, t)) => (error, (t.x, t.y)),
                None => (f32::INFINITY, last),
            };
            estimates.push(Estimate { x: at.0, y: at.1, fit_error, radius });
        }
        state = match stepped.state {
            RoleState::Pair(s) => s,
            _ => PairState::default(),
        };
    }
    Ok(out)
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
