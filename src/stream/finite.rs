//! Whether a step is all numbers. A finite frame far outside a model's input range can still
//! overflow its weights (140 values of 1e38 into `wafer`); a stream that kept such a step would
//! carry the infinity in its state, and every later reply would be `null`. The store refuses the
//! frame instead. The structs are taken apart field by field, so that a field added to them
//! cannot go unchecked.

use crate::filter::{PairState, PartnerResult, Step, StepResult, StreamState, TaskOutput, Track};

/// The first part of `step` that holds a value that is not a finite number, if any.
pub fn non_finite_part(step: &Step) -> Option<&'static str> {
    let Step { result, state } = step;
    result_part(result).or_else(|| (!state_is_finite(state)).then_some("next state"))
}

fn result_part(result: &StepResult) -> Option<&'static str> {
    let StepResult { output, expectation, difference, filtered, fault_score, track, partner } = result;
    let parts = [
        ("fault score", fault_score.is_finite()),
        ("output", output_is_finite(output)),
        ("expectation", expectation.as_deref().is_none_or(all)),
        ("difference", difference.as_deref().is_none_or(all)),
        ("filtered input", filtered.as_deref().is_none_or(all)),
        ("track", track.as_ref().is_none_or(track_is_finite)),
        ("partner", partner.as_deref().is_none_or(partner_is_finite)),
    ];
    parts.into_iter().find(|(_, finite)| !finite).map(|(part, _)| part)
}

fn all(values: &[f32]) -> bool {
    values.iter().all(|v| v.is_finite())
}

fn output_is_finite(output: &TaskOutput) -> bool {
    match output {
        TaskOutput::Class { index: _, probabilities } | TaskOutput::Fault { fault_type: _, probabilities } => all(probabilities),
        TaskOutput::Position { values, fit_errors, units } => all(values) && all(fit_errors) && all(units),
        TaskOutput::None => true,
    }
}

fn track_is_finite(track: &Track) -> bool {
    let Track { x, y, radius } = *track;
    all(&[x, y, radius])
}

fn partner_is_finite(partner: &PartnerResult) -> bool {
    let PartnerResult { output, track } = partner;
    output_is_finite(output) && track.as_ref().is_none_or(track_is_finite)
}

fn state_is_finite(state: &StreamState) -> bool {
    let StreamState { basis, track, pair } = state;
    basis.as_deref().is_none_or(all) && track.as_ref().is_none_or(track_is_finite) && pair.as_deref().is_none_or(pair_is_finite)
}

fn pair_is_finite(pair: &PairState) -> bool {
    let PairState { partner, candidates, crossed: _ } = pair;
    partner.as_ref().is_none_or(track_is_finite) && candidates.iter().flatten().all(|c| c.x.is_finite() && c.y.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::Candidate;

    fn finite_step() -> Step {
        Step {
            result: StepResult {
                output: TaskOutput::Position { values: vec![1.0], fit_errors: vec![0.5], units: vec![0.1, 0.2] },
                expectation: Some(vec![0.0; 3]),
                difference: Some(vec![0.0; 3]),
                filtered: None,
                fault_score: 0.25,
                track: Some(Track { x: 1.0, y: 2.0, radius: 3.0 }),
                partner: Some(Box::new(PartnerResult {
                    output: TaskOutput::Class { index: 0, probabilities: vec![1.0] },
                    track: None,
                })),
            },
            state: StreamState {
                basis: Some(vec![0.5; 4].into()),
                track: None,
                pair: Some(Box::new(PairState {
                    partner: None,
                    candidates: [Some(Candidate { x: 1.0, y: 1.0, frames: 2 }), None],
                    crossed: 0,
                })),
            },
        }
    }

    #[test]
    fn every_part_of_a_step_is_checked() {
        assert_eq!(non_finite_part(&finite_step()), None);
        let spoilt: [(&str, fn(&mut Step, f32)); 8] = [
            ("fault score", |s, v| s.result.fault_score = v),
            ("output", |s, v| {
                if let TaskOutput::Position { units, .. } = &mut s.result.output {
                    units[1] = v;
                }
            }),
            ("expectation", |s, v| s.result.expectation.as_mut().expect("set")[2] = v),
            ("difference", |s, v| s.result.difference.as_mut().expect("set")[0] = v),
            ("track", |s, v| s.result.track.as_mut().expect("set").radius = v),
            ("partner", |s, v| s.result.partner.as_mut().expect("set").track = Some(Track { x: v, y: 0.0, radius: 1.0 })),
            ("next state", |s, v| s.state.basis.as_mut().expect("set")[3] = v),
            ("next state", |s, v| s.state.pair.as_mut().expect("set").candidates[0].as_mut().expect("set").y = v),
        ];
        for (part, spoil) in spoilt {
            for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                let mut step = finite_step();
                spoil(&mut step, bad);
                assert_eq!(non_finite_part(&step), Some(part), "{part} = {bad}");
            }
        }
    }
}
