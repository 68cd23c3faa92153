//! The four trackers of Table 1, all driven through the served step (`filter::step`).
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
//! Every tracker starts from the target's labelled position in the first frame (the paper's
//! tracker was started on the hand); the reported position is what the tracker believes after
//! the frame (for the expectation methods, the track's centre).

use super::scene::SIDE;
use crate::filter::readout::fit_gaussian;
use crate::filter::{step, Axis, FrameError, Model, Readout, Role, Saliency, StreamState, TaskOutput, Track};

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

/// Tracks one sequence with `method`, starting at `start`. Units are read as pixels, so the
/// model must have a 48-unit-per-48-pixel readout (the hand model does).
pub fn track(model: &Model, method: Method, frames: &[Vec<f32>], start: (f32, f32)) -> Result<Vec<Estimate>, FrameError> {
    let saliency = saliency_of(model).copied();
    let axes: &[Axis] = match model.task.as_ref().map(|t| &t.readout) {
        Some(Readout::Gaussian { axes }) => axes,
        _ => &[],
    };
    let mut state = StreamState {
        basis: None,
        track: saliency.filter(|_| method.salient()).map(|s| Track { x: start.0, y: start.1, radius: s.radius }),
    };
    let mut last = start;
    let mut out = Vec::with_capacity(frames.len());
    for frame in frames {
        let input_state = if method.salient() { state.clone() } else { StreamState::default() };
        let radius = input_state.track.map(|t| t.radius);
        let stepped = step(model, &input_state, frame)?;
        let TaskOutput::Position { values, fit_errors, units } = stepped.result.output else {
            out.push(Estimate { x: last.0, y: last.1, fit_error: f32::INFINITY, radius });
            continue;
        };
        // The re-acquisition rule judges the network's own output, before any weighting.
        let fit_error = fit_errors.iter().copied().fold(0.0, f32::max);
        let peak = Saliency::weakest_peak(&units, axes);
        let mut position = (values.first().copied().unwrap_or(last.0), values.get(1).copied().unwrap_or(last.1));
        if method.heuristic() {
            let (x, y) = heuristic_fit(&units, last);
            position = if (x - last.0).abs() > MAX_JUMP || (y - last.1).abs() > MAX_JUMP { last } else { (x, y) };
        }
        state = match (method, saliency) {
            (Method::ExpectationHeuristics, Some(s)) => {
                StreamState { basis: None, track: Some(s.next_track(state.track.as_ref(), position.0, position.1, peak)) }
            }
            _ => stepped.state,
        };
        if let Some(t) = state.track.filter(|_| method.salient()) {
            position = (t.x, t.y);
        }
        last = position;
        out.push(Estimate { x: position.0, y: position.1, fit_error, radius });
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
