//! Whether a step is all numbers. A finite frame far outside a model's input range can still
//! overflow its weights (140 values of 1e38 into `wafer`); a stream that kept such a step would
//! carry the infinity in its state, and every later reply would be `null`. The store refuses the
//! frame instead. The structs are taken apart field by field, so that a field added to them
//! cannot go unchecked.

use crate::filter::{
    EmphasizeState, LearnedState, PairOutput, PairState, PartnerResult, RoleOutput, RoleState, SaliencyState, Step, StepResult,
    TaskOutput, Track,
};

/// The first part of `step` that holds a value that is not a finite number, if any.
pub fn non_finite_part(step: &Step) -> Option<&'static str> {
    let Step { result, state } = step;
    result_part(result).or_else(|| (!state_is_finite(state)).then_some("next state"))
}

fn result_part(result: &StepResult) -> Option<&'static str> {
    let StepResult { output, expectation, difference, filtered, fault_score, statistic, role } = result;
    let parts = [
        ("fault score", fault_score.is_finite()),
        ("statistic", statistic.is_none_or(f32::is_finite)),
        ("output", output_is_finite(output)),
        ("expectation", expectation.as_deref().is_none_or(all)),
        ("difference", difference.as_deref().is_none_or(all)),
        ("filtered input", filtered.as_deref().is_none_or(all)),
        ("track", role_output_is_finite(role)),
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

fn role_output_is_finite(role: &RoleOutput) -> bool {
    match role {
        RoleOutput::Deemphasize | RoleOutput::Observe | RoleOutput::Emphasize => true,
        RoleOutput::Saliency { track } => track.as_ref().is_none_or(track_is_finite),
        RoleOutput::Pair(PairOutput { track, partner: PartnerResult { output, track: partner_track } }) => {
            track.as_ref().is_none_or(track_is_finite)
                && output_is_finite(output)
                && partner_track.as_ref().is_none_or(track_is_finite)
        }
    }
}

fn state_is_finite(state: &RoleState) -> bool {
    match state {
        RoleState::Deemphasize(LearnedState { basis }) | RoleState::Observe(LearnedState { basis }) => {
            basis.as_deref().is_none_or(all)
        }
        RoleState::Emphasize(EmphasizeState { fed, tracked }) => {
            fed.as_deref().is_none_or(all) && tracked.is_none_or(|t| all(&[t.short, t.mean, t.spread]))
        }
        RoleState::Saliency(SaliencyState { track }) => track.as_ref().is_none_or(track_is_finite),
        RoleState::Pair(PairState { first, partner, candidates, crossed: _ }) => {
            first.as_ref().is_none_or(track_is_finite)
                && partner.as_ref().is_none_or(track_is_finite)
                && candidates.iter().flatten().all(|c| c.x.is_finite() && c.y.is_finite())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::Candidate;

    fn pair_step() -> Step {
        Step {
            result: StepResult {
                output: TaskOutput::Position { values: vec![1.0], fit_errors: vec![0.5], units: vec![0.1, 0.2] },
                expectation: Some(vec![0.0; 3]),
                difference: Some(vec![0.0; 3]),
                filtered: None,
                fault_score: 0.25,
                statistic: Some(2.0),
                role: RoleOutput::Pair(PairOutput {
                    track: Some(Track { x: 1.0, y: 2.0, radius: 3.0 }),
                    partner: PartnerResult { output: TaskOutput::Class { index: 0, probabilities: vec![1.0] }, track: None },
                }),
            },
            state: RoleState::Pair(PairState {
                first: Some(Track { x: 1.0, y: 2.0, radius: 3.0 }),
                partner: None,
                candidates: [Some(Candidate { x: 1.0, y: 1.0, frames: 2 }), None],
                crossed: 0,
            }),
        }
    }

    fn learned_step() -> Step {
        let mut step = pair_step();
        step.result.role = RoleOutput::Deemphasize;
        step.state = RoleState::Deemphasize(LearnedState { basis: Some(vec![0.5; 4].into()) });
        step
    }

    #[test]
    fn every_part_of_a_step_is_checked() {
        assert_eq!(non_finite_part(&pair_step()), None);
        assert_eq!(non_finite_part(&learned_step()), None);
        type Spoil = fn(&mut Step, f32);
        type Case = (fn() -> Step, &'static str, Spoil);
        let spoilt: [Case; 10] = [
            (pair_step, "fault score", |s, v| s.result.fault_score = v),
            (pair_step, "statistic", |s, v| s.result.statistic = Some(v)),
            (pair_step, "output", |s, v| {
                if let TaskOutput::Position { units, .. } = &mut s.result.output {
                    units[1] = v;
                }
            }),
            (pair_step, "expectation", |s, v| s.result.expectation.as_mut().expect("set")[2] = v),
            (pair_step, "difference", |s, v| s.result.difference.as_mut().expect("set")[0] = v),
            (pair_step, "track", |s, v| {
                if let RoleOutput::Pair(p) = &mut s.result.role {
                    p.track.as_mut().expect("set").radius = v;
                }
            }),
            (pair_step, "track", |s, v| {
                if let RoleOutput::Pair(p) = &mut s.result.role {
                    p.partner.track = Some(Track { x: v, y: 0.0, radius: 1.0 });
                }
            }),
            (learned_step, "next state", |s, v| {
                if let RoleState::Deemphasize(LearnedState { basis: Some(b) }) = &mut s.state {
                    b[3] = v;
                }
            }),
            (pair_step, "next state", |s, v| {
                if let RoleState::Pair(p) = &mut s.state {
                    p.candidates[0].as_mut().expect("set").y = v;
                }
            }),
            (pair_step, "next state", |s, v| {
                if let RoleState::Pair(p) = &mut s.state {
                    p.first.as_mut().expect("set").x = v;
                }
            }),
        ];
        for (make, part, spoil) in spoilt {
            for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                let mut step = make();
                spoil(&mut step, bad);
                assert_eq!(non_finite_part(&step), Some(part), "{part} = {bad}");
            }
        }
    }
}
