use super::step::{calibrated, read, run_task};
use super::{Model, ModelError, Shape, Step, StepResult, StreamState, TaskOutput};

/// The a-priori expectation: the target will be near where it was. Inputs outside a circle
/// around the last position go to the background; inside they are untouched.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Saliency {
    /// Radius in pixels while the track is good (from frame rate and target size).
    pub radius: f32,
    /// Re-acquisition: each frame whose fit error exceeds `lost_error` widens the circle by
    /// `growth` pixels, up to `max_radius`; a good fit shrinks it back to `radius`.
    pub max_radius: f32,
    pub growth: f32,
    pub lost_error: f32,
}

/// Where the target was last seen, and how wide the salient circle is now.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Track {
    pub x: f32,
    pub y: f32,
    pub radius: f32,
}

impl Saliency {
    pub fn validate(&self) -> Result<(), ModelError> {
        let ok = self.radius > 0.0 && self.max_radius >= self.radius && self.growth >= 0.0 && self.lost_error >= 0.0;
        if ok && [self.radius, self.max_radius, self.growth, self.lost_error].iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(ModelError::Inconsistent("saliency radii must be finite with 0 < radius <= max_radius"))
        }
    }

    /// 1 inside the salient circle, 0 outside; all 1 when there is no track yet.
    pub fn mask(&self, shape: Shape, track: Option<&Track>) -> Vec<f32> {
        let Some(t) = track else { return vec![1.0; shape.len()] };
        let r2 = t.radius * t.radius;
        (0..shape.len())
            .map(|i| {
                let (row, col) = ((i / shape.cols()) as f32, (i % shape.cols()) as f32);
                if (col - t.x).powi(2) + (row - t.y).powi(2) <= r2 {
                    1.0
                } else {
                    0.0
                }
            })
            .collect()
    }

    /// The track after a new estimate `(x, y)` whose fit error is `fit_error`.
    pub fn next_track(&self, previous: Option<&Track>, x: f32, y: f32, fit_error: f32) -> Track {
        match previous {
            Some(p) if fit_error > self.lost_error => {
                Track { x: p.x, y: p.y, radius: (p.radius + self.growth).min(self.max_radius) }
            }
            _ => Track { x, y, radius: self.radius },
        }
    }
}

/// A-priori saliency around the last position.
pub(super) fn step(model: &Model, state: &StreamState, frame: &[f32], saliency: &Saliency) -> Step {
    let track = state.track.as_ref();
    let mask = saliency.mask(model.shape, track);
    let filtered: Vec<f32> =
        frame.iter().zip(&model.background).zip(&mask).map(|((&x, &b), &m)| if m > 0.0 { x } else { b }).collect();
    let difference: Vec<f32> = frame.iter().zip(&filtered).map(|(x, f)| (x - f).abs()).collect();
    let (units, _) = run_task(model, &filtered);
    let output = read(model, units);
    let (next_track, fit_error) = match &output {
        TaskOutput::Position { values, fit_errors, .. } if values.len() == 2 => {
            let error = fit_errors.iter().copied().fold(0.0, f32::max);
            (Some(saliency.next_track(track, values[0], values[1], error)), Some(error))
        }
        _ => (state.track, None),
    };
    Step {
        result: StepResult {
            output,
            expectation: track.map(|_| mask),
            difference: Some(difference),
            filtered: Some(filtered),
            fault_score: calibrated(model, fit_error),
        },
        state: StreamState { expected: None, track: next_track },
    }
}
