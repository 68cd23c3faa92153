//! The hand network (`48×48 → hidden → 2 × 48` Gaussian outputs) and the served model.

use ndarray::Array2;
use rand::Rng;

use super::scene::{self, Hand, Motion, HAND_RADIUS, MAX_STEP, SIDE};
use crate::filter::readout::gaussian_target;
use crate::filter::{
    step, Axis, Calibration, Input, InputRange, Model, Readout, Role, RoleState, Saliency, Shape, Target, TaskNet, TaskOutput,
    Track,
};
use crate::net::{fit, rng_from_seed, Activation, Network, Optimizer, Samples, TrainConfig};
use crate::tasks::TaskError;

const HIDDEN: usize = 24;
/// Share of clean (training-like) frames on which the network's output may count as "no
/// target in view": below that low tail of the output peak the salient circle widens (the
/// re-acquisition rule).
pub const LOST_RATE: f32 = 0.02;
/// Share of the salient radius seen at full weight (3.6 of 9 px: about the hand's own disc).
/// Chosen on validation seeds 11..13 and confirmed on 21..23 (BENCHMARKS.md, `## Hand`).
pub const SALIENT_CORE: f32 = 0.4;
/// How far off the hand the salient region of a masked training copy may be centred (pixels).
pub const MASK_JITTER: f32 = 4.0;

/// How much simple training data to generate. The full size, 36 sequences of 200 frames, was
/// chosen on dev seeds (session 7, BENCHMARKS.md `## Hand`): against 12, the two-hand tracker gains
/// about 2 points on every dev range (48 gave no more), because its whole-frame exclusion search
/// needs a network that finds a hand anywhere in the frame.
#[derive(Clone, Copy, Debug)]
pub struct TrainSize {
    pub sequences: usize,
    pub frames: usize,
    pub max_epochs: usize,
}

impl TrainSize {
    pub const FULL: TrainSize = TrainSize { sequences: 36, frames: 200, max_epochs: 60 };
}

/// Labelled training frames: inputs and (x, y) in pixels of the 48×48 frame.
pub struct Examples {
    pub inputs: Array2<f32>,
    pub positions: Vec<(f32, f32)>,
}

impl Examples {
    pub fn from_rows(rows: Vec<Vec<f32>>, positions: Vec<(f32, f32)>) -> Result<Self, TaskError> {
        let n = rows.len();
        let inputs = Array2::from_shape_vec((n, scene::PIXELS), rows.concat())
            .map_err(|_| TaskError::Ragged { what: "training frames" })?;
        Ok(Examples { inputs, positions })
    }

    /// Simple sequences in which only `hand` moves.
    pub fn simple(hand: Hand, size: TrainSize, seed: u64) -> Result<Self, TaskError> {
        let (mut rows, mut positions) = (Vec::new(), Vec::new());
        for k in 0..size.sequences {
            let seq = scene::generate(Motion::Only(hand), size.frames, seed.wrapping_mul(7919).wrapping_add(k as u64));
            positions.extend_from_slice(seq.hand(hand));
            rows.extend(seq.frames);
        }
        Self::from_rows(rows, positions)
    }

    /// These frames, each followed by a copy seen through the salient region centred a little off
    /// the hand (uniformly within [`MASK_JITTER`] px), as the tracker's region is at run time (the
    /// background is 0, so masking is a product): the network learns to place a hand the region's
    /// falloff has partly faded. The whole frames stay, so the bare network (method 1) is trained
    /// as before.
    fn with_masked_copies(&self, seed: u64) -> Result<Self, TaskError> {
        let shape = Shape::new(SIDE, SIDE)?;
        let region = saliency(0.0);
        let mut rng = rng_from_seed(seed ^ 0x6d61_736b);
        let (mut rows, mut positions) =
            (Vec::with_capacity(2 * self.positions.len()), Vec::with_capacity(2 * self.positions.len()));
        for (row, &(x, y)) in self.inputs.outer_iter().zip(&self.positions) {
            let (angle, r) = (rng.random_range(0.0..std::f32::consts::TAU), MASK_JITTER * rng.random::<f32>().sqrt());
            let centre = Track { x: x + r * angle.cos(), y: y + r * angle.sin(), radius: region.radius };
            let mask = region.mask(shape, Some(&centre));
            rows.push(row.to_vec());
            rows.push(row.iter().zip(&mask).map(|(v, m)| v * m).collect());
            positions.extend([(x, y), (x, y)]);
        }
        Self::from_rows(rows, positions)
    }

    fn targets(&self) -> Array2<f32> {
        let mut t = Array2::zeros((self.positions.len(), 2 * SIDE));
        for (mut row, &(x, y)) in t.outer_iter_mut().zip(&self.positions) {
            let target = [gaussian_target(SIDE, x), gaussian_target(SIDE, y)].concat();
            row.iter_mut().zip(target).for_each(|(r, v)| *r = v);
        }
        t
    }
}

pub fn readout() -> Readout {
    Readout::Gaussian {
        axes: vec![Axis { name: "x".into(), units: SIDE, pixels: SIDE }, Axis { name: "y".into(), units: SIDE, pixels: SIDE }],
    }
}

/// Input → tanh hidden → logistic x and y units, on squared error to the Gaussian targets, over
/// `examples` and their masked copies.
pub fn train_task(examples: &Examples, max_epochs: usize, seed: u64) -> Result<TaskNet, TaskError> {
    let examples = examples.with_masked_copies(seed)?;
    let mut net = Network::random(scene::PIXELS, &[(HIDDEN, Activation::Tanh), (2 * SIDE, Activation::Logistic)], seed);
    let targets = examples.targets();
    let config = TrainConfig {
        optimizer: Optimizer::adam(0.002),
        batch_size: 32,
        max_epochs,
        patience: 8,
        progress: crate::progress::terminal(),
        ..TrainConfig::new(crate::net::Loss::MeanSquared, seed)
    };
    fit(&mut net, Samples::new(examples.inputs.view(), targets.view()), None, &config)?;
    Ok(TaskNet { net, hidden_layers: 1, readout: readout() })
}

/// The salient circle: the hand's radius plus two frames of the fastest motion (one for the
/// hand's move since the last frame, one for the last estimate's own error), widening by one
/// frame of motion per frame without a clear target, up to half the image. Full weight over
/// the inner [`SALIENT_CORE`] of the radius, fading to none at its edge.
pub fn saliency(lost_peak: f32) -> Saliency {
    Saliency {
        radius: HAND_RADIUS + 2.0 * MAX_STEP,
        core: SALIENT_CORE,
        max_radius: SIDE as f32 / 2.0,
        growth: MAX_STEP,
        lost_peak,
    }
}

/// For each frame seen whole (no salient region): the worse axis's fit error and the weaker
/// axis's output peak.
pub fn fit_quality(model: &Model, frames: impl IntoIterator<Item = Vec<f32>>) -> Result<(Vec<f32>, Vec<f32>), TaskError> {
    let (mut errors, mut peaks) = (Vec::new(), Vec::new());
    let axes = match model.task().map(|t| &t.readout) {
        Some(Readout::Gaussian { axes }) => axes.clone(),
        _ => Vec::new(),
    };
    for frame in frames {
        let output = step(model, &RoleState::new(model), &frame)?.result.output;
        if let (Some(error), TaskOutput::Position { units, .. }) = (output.worst_fit_error(), &output) {
            errors.push(error);
            peaks.push(Saliency::weakest_peak(units, &axes));
        }
    }
    Ok((errors, peaks))
}

/// A servable model around `task`: a-priori saliency, background 0 (no motion), the fit error
/// calibrated on `clean` frames (the fault score), whose output peaks' [`LOST_RATE`] low tail
/// sets the re-acquisition threshold.
pub fn build_model(name: &str, task: TaskNet, clean: impl IntoIterator<Item = Vec<f32>>) -> Result<Model, TaskError> {
    let input = Input::new(Shape::new(SIDE, SIDE)?, InputRange::UNIT, vec![0.0; scene::PIXELS])?;
    // The whole-frame fit (no track yet) does not depend on the region or the calibration.
    let unset = Model::new(name, input.clone(), Role::Saliency(Target::new(task.clone(), saliency(0.0), None)?))?;
    let (errors, mut peaks) = fit_quality(&unset, clean)?;
    let calibration =
        Calibration::from_normal(errors).ok_or(TaskError::Degenerate("no frame gave a finite fit error to calibrate on"))?;
    peaks.retain(|p| p.is_finite());
    peaks.sort_by(f32::total_cmp);
    let lost_peak = peaks.get((LOST_RATE * peaks.len() as f32) as usize).copied().unwrap_or(0.0);
    Ok(Model::new(name, input, Role::Saliency(Target::new(task, saliency(lost_peak), Some(calibration))?))?)
}

/// Trains the network for `hand` on simple sequences from `seed` and calibrates it on others.
/// The model is named `hand-<hand>`.
pub fn synthetic_model(hand: Hand, size: TrainSize, seed: u64) -> Result<Model, TaskError> {
    let examples = Examples::simple(hand, size, seed)?;
    let task = train_task(&examples, size.max_epochs, seed)?;
    let check = TrainSize { sequences: size.sequences.div_ceil(4), ..size };
    let clean = Examples::simple(hand, check, seed ^ 0xca1b)?;
    build_model(&format!("hand-{}", hand.name()), task, clean.inputs.outer_iter().map(|r| r.to_vec()).collect::<Vec<_>>())
}

/// Both hands' models for `seed`, joined as the served pair named `name` (`track::pair_model`,
/// the right hand first).
pub fn synthetic_pair(name: &str, size: TrainSize, seed: u64) -> Result<Model, TaskError> {
    let right = synthetic_model(Hand::Right, size, seed)?;
    let left = synthetic_model(Hand::Left, size, seed)?;
    Ok(super::track::pair_model(name, &right, &left)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn masked_copies_follow_each_frame_and_see_only_near_its_hand() {
        let simple = Examples::simple(Hand::Right, TrainSize { sequences: 1, frames: 20, max_epochs: 1 }, 4).expect("frames");
        let masked = simple.with_masked_copies(4).expect("copies");
        assert_eq!(masked.positions.len(), 2 * simple.positions.len());
        let reach = saliency(0.0).radius + MASK_JITTER;
        for (k, &(x, y)) in simple.positions.iter().enumerate() {
            let (whole, copy) = (masked.inputs.row(2 * k), masked.inputs.row(2 * k + 1));
            assert_eq!(whole, simple.inputs.row(k));
            assert_eq!(masked.positions[2 * k + 1], (x, y));
            for (i, (&w, &c)) in whole.iter().zip(copy).enumerate() {
                let d = ((i % SIDE) as f32 - x).hypot((i / SIDE) as f32 - y);
                assert!(c <= w && (d <= reach || c == 0.0), "frame {k} pixel {i}: {c} of {w} at {d:.1} px from the hand");
            }
            assert!(copy.sum() > 0.0 && copy.sum() < whole.sum(), "frame {k}: the copy keeps the hand, not the rest");
        }
    }
}
