use super::step::{calibrated, read, run_task};
use super::{Axis, Model, ModelError, Readout, Shape, Step, StepResult, StreamState, TaskOutput};

/// The a-priori expectation: the target will be near where it was, and nearer is likelier.
/// Inputs within the circle's core (a share `core` of its radius) around the last position
/// are untouched; from there to the radius they fade to the background (a raised-cosine
/// falloff); outside they are the background. The falloff is what keeps the track on the
/// nearer of two moving blobs when both are inside the circle: with a hard edge the other hand
/// entering the circle weighed as much as the target and the track swapped to it (BENCHMARKS.md,
/// `## Hand`).
///
/// Re-acquisition: the track counts as lost on a frame whose weaker axis's strongest output
/// unit is below `lost_peak` (the network sees no clear target in the circle; measured to
/// separate "target in the circle" from "target outside" far better than the fit error). A
/// lost frame keeps the last position and widens the circle by `growth` pixels, up to
/// `max_radius`; a seen frame moves the track to the estimate and shrinks the circle back to
/// `radius`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Saliency {
    /// Radius in pixels while the track is good (from frame rate and target size).
    pub radius: f32,
    /// Share of the radius seen at full weight (1: a hard-edged circle).
    pub core: f32,
    pub max_radius: f32,
    pub growth: f32,
    pub lost_peak: f32,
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
        let ok = self.radius > 0.0 && self.max_radius >= self.radius && self.growth >= 0.0 && (0.0..=1.0).contains(&self.core);
        if ok && [self.radius, self.max_radius, self.growth, self.lost_peak].iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(ModelError::Inconsistent("saliency radii must be finite with 0 < radius <= max_radius and core in 0..=1"))
        }
    }

    /// Each input's weight: 1 in the core, falling to 0 at the radius; all 1 when there is no
    /// track yet.
    pub fn mask(&self, shape: Shape, track: Option<&Track>) -> Vec<f32> {
        let Some(t) = track else { return vec![1.0; shape.len()] };
        let core = self.core * t.radius;
        let (core2, radius2) = (core * core, t.radius * t.radius);
        let mut mask = vec![0.0; shape.len()];
        // Only the circle's bounding box can be non-zero.
        let span = |centre: f32, len: usize| {
            let lo = (centre - t.radius).floor().max(0.0) as usize;
            let hi = ((centre + t.radius).ceil().max(-1.0) + 1.0).min(len as f32) as usize;
            lo..hi.max(lo)
        };
        let cols = span(t.x, shape.cols());
        for row in span(t.y, shape.rows()) {
            let dy2 = (row as f32 - t.y).powi(2);
            for col in cols.clone() {
                // Squared distances first: only the thin ring between core and radius needs a root.
                let d2 = (col as f32 - t.x).powi(2) + dy2;
                mask[row * shape.cols() + col] = if d2 <= core2 {
                    1.0
                } else if d2 >= radius2 {
                    0.0
                } else {
                    0.5 * (1.0 + (std::f32::consts::PI * (d2.sqrt() - core) / (t.radius - core)).cos())
                };
            }
        }
        mask
    }

    /// The weaker axis's strongest unit of a Gaussian readout's outputs (0 when there are none).
    pub fn weakest_peak(units: &[f32], axes: &[Axis]) -> f32 {
        let mut offset = 0;
        let mut weakest = f32::INFINITY;
        for axis in axes {
            let top = units.get(offset..offset + axis.units).map_or(0.0, |u| u.iter().copied().fold(0.0, f32::max));
            weakest = weakest.min(top);
            offset += axis.units;
        }
        if weakest.is_finite() {
            weakest
        } else {
            0.0
        }
    }

    /// The track after a new estimate `(x, y)` whose weakest output peak is `peak`.
    pub fn next_track(&self, previous: Option<&Track>, x: f32, y: f32, peak: f32) -> Track {
        match previous {
            Some(p) if peak.is_nan() || peak < self.lost_peak => {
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
    let filtered: Vec<f32> = frame.iter().zip(&model.background).zip(&mask).map(|((&x, &b), &m)| b + m * (x - b)).collect();
    let difference: Vec<f32> = frame.iter().zip(&filtered).map(|(x, f)| (x - f).abs()).collect();
    let (units, _) = run_task(model, &filtered);
    let output = read(model, units);
    let (next_track, fit_error) = match (&output, model.task.as_ref().map(|t| &t.readout)) {
        (TaskOutput::Position { values, fit_errors, units }, Some(Readout::Gaussian { axes })) if values.len() == 2 => {
            let error = fit_errors.iter().copied().fold(0.0, f32::max);
            let peak = Saliency::weakest_peak(units, axes);
            (Some(saliency.next_track(track, values[0], values[1], peak)), Some(error))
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
        state: StreamState { basis: None, track: next_track },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The weight rule written plainly over every pixel.
    fn naive(s: &Saliency, shape: Shape, t: &Track) -> Vec<f32> {
        let core = s.core * t.radius;
        (0..shape.len())
            .map(|i| {
                let d = ((i % shape.cols()) as f32 - t.x).hypot((i / shape.cols()) as f32 - t.y);
                if d <= core {
                    1.0
                } else if d >= t.radius {
                    0.0
                } else {
                    0.5 * (1.0 + (std::f32::consts::PI * (d - core) / (t.radius - core)).cos())
                }
            })
            .collect()
    }

    #[test]
    fn bounding_box_mask_matches_the_plain_rule_everywhere() {
        let s = Saliency { radius: 9.0, max_radius: 24.0, growth: 3.0, lost_peak: 0.1, core: 0.4 };
        let shape = Shape::new(48, 48).expect("shape");
        for (x, y, radius) in
            [(20.3, 17.8, 9.0), (0.0, 0.0, 9.0), (47.0, 47.0, 24.0), (-5.0, 60.0, 9.0), (100.0, 3.0, 9.0), (24.5, 24.5, 0.5)]
        {
            let t = Track { x, y, radius };
            let fast = s.mask(shape, Some(&t));
            for (i, (a, b)) in fast.iter().zip(naive(&s, shape, &t)).enumerate() {
                assert!((a - b).abs() < 1e-5, "track ({x}, {y}, r {radius}) pixel {i}: {a} vs {b}");
            }
        }
    }
}
