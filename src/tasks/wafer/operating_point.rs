//! The operating point of a softmax fault classifier: how much evidence it takes to flag a row.
//!
//! Trained on balanced classes, argmax flags a row as soon as a fault class edges out the normal
//! one, which says nothing about how many normal rows that flags. Instead the normal logit gets
//! an offset chosen so that a stated share of fault-free validation rows (stepped through as a
//! stream, feed policy included) is flagged. The offset is folded into the output layer's bias,
//! so the model file and the served step are unchanged, and a flagged row's type (the largest
//! fault logit) is the same as before.
//!
//! The offset only ever adds sensitivity: where the validation rows say argmax already flags more
//! than the stated share, argmax stays. Runs differ in their drift and maintenances, so a
//! validation run whose good wafers look harder than the test run's would otherwise make the
//! detector stricter than it was trained to be (on development seed 101 that missed 14% of the
//! faults, against 4% with this rule).

use ndarray::{Array1, ArrayView2};

use crate::filter::{step, Detector, Judge, Model, Role, RoleState, TaskOutput};
use crate::net::{Dense, NetError, Network};
use crate::tasks::TaskError;

/// Passes over the validation stream: the offset changes which rows feed the expectation, so
/// the rate is measured again with the first offset in place and corrected once.
const PASSES: usize = 2;

/// The normal logit minus the largest fault logit: the row is flagged when this is below 0.
pub fn margin(logits: &[f32]) -> f32 {
    let fault = logits.iter().skip(1).copied().fold(f32::NEG_INFINITY, f32::max);
    logits.first().copied().unwrap_or(0.0) - fault
}

/// The offset to add to the normal logit so that a share `rate` of `normal_margins` is flagged
/// (lies below 0 after the shift): minus the `rate` quantile of the margins, halfway between
/// neighbouring values. `None` without margins.
pub fn offset_for(normal_margins: &[f32], rate: f32) -> Option<f32> {
    let mut sorted: Vec<f32> = normal_margins.iter().copied().filter(|m| m.is_finite()).collect();
    sorted.sort_by(f32::total_cmp);
    let flagged = ((rate.clamp(0.0, 1.0) * sorted.len() as f32).round() as usize).min(sorted.len());
    let quantile = match flagged {
        0 => *sorted.first()?,
        k if k == sorted.len() => sorted[k - 1] + 1.0,
        k => 0.5 * (sorted[k - 1] + sorted[k]),
    };
    Some(-quantile)
}

/// The offset the classifiers get: [`offset_for`], but never above 0 (never stricter than argmax).
pub fn sensitivity_offset(normal_margins: &[f32], rate: f32) -> Option<f32> {
    offset_for(normal_margins, rate).map(|o| o.min(0.0))
}

/// `net` with `offset` added to its first output (the normal class's logit).
pub fn shift_normal_logit(net: &Network, offset: f32) -> Result<Network, NetError> {
    let mut layers = net.layers().to_vec();
    let last = layers.last().ok_or(NetError::Empty)?;
    let mut bias: Array1<f32> = last.bias().clone();
    if let Some(b) = bias.first_mut() {
        *b += offset;
    }
    let shifted = Dense::from_parts(last.weights().clone(), bias, last.activation())?;
    let end = layers.len() - 1;
    layers[end] = shifted;
    Network::from_layers(layers)
}

/// [`margin`] from the softmax of the logits, as a step reports them: the log ratio of the normal
/// class's probability to the largest fault class's. Probabilities are floored at the smallest
/// normal f32, so a class whose exponential underflowed gives a large finite margin, not ±∞.
pub fn margin_of_probabilities(probabilities: &[f32]) -> f32 {
    let log = |p: f32| p.max(f32::MIN_POSITIVE).ln();
    let fault = probabilities.iter().skip(1).copied().fold(0.0, f32::max);
    log(probabilities.first().copied().unwrap_or(1.0)) - log(fault)
}

/// The detector's margins on the normal rows of `rows`, stepped through `model` as one stream
/// (the step has already run the detector, so its probabilities give the margin).
fn stream_margins(model: &Model, rows: ArrayView2<f32>, labels: &[Option<usize>]) -> Result<Vec<f32>, TaskError> {
    let Role::Emphasize(role) = model.role() else { return Ok(Vec::new()) };
    if role.detector().is_none() {
        return Ok(Vec::new());
    }
    let mut state = RoleState::new(model);
    let mut margins = Vec::new();
    for (row, label) in rows.outer_iter().zip(labels) {
        let s = step(model, &state, &row.to_vec())?;
        if let (None, TaskOutput::Fault { probabilities, .. }) = (label, &s.result.output) {
            margins.push(margin_of_probabilities(probabilities));
        }
        state = s.state;
    }
    Ok(margins)
}

/// `model` with its detector shifted so that a share `rate` of the normal validation rows is
/// flagged (or argmax left where it flags more). A model without a detector is returned as it
/// is.
pub fn set_for_stream(mut model: Model, rows: ArrayView2<f32>, labels: &[Option<usize>], rate: f32) -> Result<Model, TaskError> {
    for _ in 0..PASSES {
        let Some(offset) = sensitivity_offset(&stream_margins(&model, rows, labels)?, rate) else { return Ok(model) };
        let (name, input, role) = model.into_parts();
        let role = match role {
            Role::Emphasize(e) => match e.detector() {
                Some(d) => {
                    let shifted = Detector { net: shift_normal_logit(&d.net, offset)?, ..d.clone() };
                    Role::Emphasize(e.with_judge(Judge::Detector(shifted))?)
                }
                None => Role::Emphasize(e),
            },
            other => other,
        };
        model = Model::new(name, input, role)?;
    }
    Ok(model)
}

/// `net` (a classifier of single rows) shifted so that a share `rate` of the normal validation
/// rows is flagged (or left at argmax where it flags more).
pub fn set_for_rows(net: &Network, rows: ArrayView2<f32>, labels: &[Option<usize>], rate: f32) -> Result<Network, NetError> {
    let logits = net.forward_batch(rows);
    let margins: Vec<f32> =
        logits.outer_iter().zip(labels).filter(|(_, l)| l.is_none()).map(|(z, _)| margin(&z.to_vec())).collect();
    match sensitivity_offset(&margins, rate) {
        Some(offset) => shift_normal_logit(net, offset),
        None => Ok(net.clone()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_offset_flags_the_stated_share() {
        let margins: Vec<f32> = (0..200).map(|i| i as f32 * 0.1 - 2.0).collect();
        for rate in [0.0, 0.01, 0.05, 0.2] {
            let offset = offset_for(&margins, rate).expect("margins");
            let flagged = margins.iter().filter(|&&m| m + offset < 0.0).count();
            assert_eq!(flagged, (rate * 200.0).round() as usize, "rate {rate}");
        }
        assert!(offset_for(&[], 0.01).is_none());
        // Where argmax already flags more than asked (10 of 200 margins are below 0), it stays.
        assert_eq!(sensitivity_offset(&margins, 0.01), Some(0.0));
        assert!(sensitivity_offset(&margins, 0.2).is_some_and(|o| o < 0.0));
    }

    #[test]
    fn shifting_moves_only_the_normal_logit() {
        let net = Network::random(3, &[(4, crate::net::Activation::Tanh), (3, crate::net::Activation::Linear)], 2);
        let x = [0.3f32, -0.2, 0.9];
        let (before, after) = (net.forward_vec(&x), shift_normal_logit(&net, 1.5).expect("shift").forward_vec(&x));
        assert!((after[0] - before[0] - 1.5).abs() < 1e-5);
        assert_eq!(&after[1..], &before[1..]);
    }

    #[test]
    fn the_margin_from_probabilities_matches_the_logits() {
        let logits = [2.0f32, -1.0, 0.5, 1.2];
        let mut p = logits.to_vec();
        crate::net::softmax_in_place(&mut p);
        assert!((margin_of_probabilities(&p) - margin(&logits)).abs() < 1e-5);
        // An underflowed class gives a large finite margin.
        assert!(margin_of_probabilities(&[1.0, 0.0, 0.0]).is_finite());
        assert!(margin_of_probabilities(&[0.0, 1.0, 0.0]) < -80.0);
    }
}
