//! A step's result as the protocol's named output tensors, and the inputs and outputs a model
//! declares in its metadata. The names follow the native reply: `output` is the task output's
//! numbers (a position per readout axis, or the class or fault probabilities), with the rest of
//! the native `output` object beside it (`class`, `fault_type`, `fit_errors`, `units`, the hand
//! models' `track` and the pair's `partner_*`), then `expectation`, `difference` and
//! `fault_score`. A member the native reply gives as `null` (the expectation of a stream's first
//! frame, a lost track) is left out of the reply.

use crate::filter::{Model, Role, RoleOutput, RoleState, StepResult, TaskOutput, Track};

use super::tensor::{Datatype, Values};

/// The name of the one input.
pub const INPUT: &str = "frame";

/// One output tensor of a reply.
#[derive(Debug, PartialEq)]
pub struct Output<'a> {
    pub name: &'static str,
    pub shape: Vec<i64>,
    pub values: Values<'a>,
}

/// A tensor as metadata declares it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Declared {
    pub name: &'static str,
    pub datatype: Datatype,
    pub shape: Vec<i64>,
}

fn floats<'a>(name: &'static str, values: &'a [f32]) -> Output<'a> {
    Output { name, shape: vec![values.len() as i64], values: Values::F32(values) }
}

fn track<'a>(name: &'static str, t: Option<Track>) -> Option<Output<'a>> {
    t.map(|t| Output { name, shape: vec![3], values: Values::Owned(vec![t.x, t.y, t.radius]) })
}

/// The task output's tensors, named by `names` (the model's own, or the pair partner's).
fn task<'a>(output: &'a TaskOutput, names: [&'static str; 4], out: &mut Vec<Output<'a>>) {
    let [main, class, fit_errors, units] = names;
    match output {
        TaskOutput::Class { index, probabilities } => {
            out.push(floats(main, probabilities));
            out.push(Output { name: class, shape: vec![1], values: Values::I64(*index as i64) });
        }
        TaskOutput::Position { values, fit_errors: errors, units: raw } => {
            out.push(floats(main, values));
            out.push(floats(fit_errors, errors));
            out.push(floats(units, raw));
        }
        TaskOutput::Fault { fault_type, probabilities } => {
            out.push(floats(main, probabilities));
            // -1: normal; otherwise the index into the model's fault types (`GET /v1/models`).
            let index = fault_type.map_or(-1, |i| i as i64);
            out.push(Output { name: "fault_type", shape: vec![1], values: Values::I64(index) });
        }
        TaskOutput::None => {}
    }
}

const OWN: [&str; 4] = ["output", "class", "fit_errors", "units"];
const PARTNER: [&str; 4] = ["partner_output", "partner_class", "partner_fit_errors", "partner_units"];

/// Every output of a step that has a value, in [`ORDER`].
pub fn of<'a>(model: &Model, result: &'a StepResult) -> Vec<Output<'a>> {
    let mut out = Vec::with_capacity(12);
    task(&result.output, OWN, &mut out);
    match &result.role {
        RoleOutput::Saliency { track: t } => out.extend(track("track", *t)),
        RoleOutput::Pair(p) => {
            out.extend(track("track", p.track));
            task(&p.partner.output, PARTNER, &mut out);
            out.extend(track("partner_track", p.partner.track));
        }
        RoleOutput::Deemphasize | RoleOutput::Observe | RoleOutput::Emphasize => {}
    }
    let shape = model.shape();
    let map = |name, values: &'a Option<Vec<f32>>| {
        values.as_deref().map(|v| Output { name, shape: vec![shape.rows() as i64, shape.cols() as i64], values: Values::F32(v) })
    };
    out.extend(map("expectation", &result.expectation));
    out.extend(map("difference", &result.difference));
    out.push(Output { name: "fault_score", shape: vec![1], values: Values::F32(std::slice::from_ref(&result.fault_score)) });
    out
}

/// Every output name, in the order replies and metadata list them.
const ORDER: [&str; 14] = [
    "output",
    "class",
    "fault_type",
    "fit_errors",
    "units",
    "track",
    "partner_output",
    "partner_class",
    "partner_fit_errors",
    "partner_units",
    "partner_track",
    "expectation",
    "difference",
    "fault_score",
];

/// The model's outputs: those of a step of its background from a fresh state (every output's
/// size is fixed by the model), with the ones such a step may leave out (the expectation of a
/// first frame, a track not yet found) declared too.
pub fn declared(model: &Model) -> Vec<Declared> {
    let shape = model.shape();
    let map = vec![shape.rows() as i64, shape.cols() as i64];
    let probe = crate::filter::step(model, &RoleState::new(model), model.background()).ok();
    let mut list: Vec<Declared> = probe
        .as_ref()
        .map(|p| of(model, &p.result))
        .unwrap_or_default()
        .into_iter()
        .map(|o| Declared { name: o.name, datatype: o.values.datatype(), shape: o.shape })
        .collect();
    let mut extra = vec![("expectation", map.clone()), ("difference", map)];
    if matches!(model.role(), Role::Saliency(_) | Role::Pair(_)) {
        extra.push(("track", vec![3]));
    }
    if matches!(model.role(), Role::Pair(_)) {
        extra.push(("partner_track", vec![3]));
    }
    for (name, shape) in extra {
        if !list.iter().any(|d| d.name == name) {
            list.push(Declared { name, datatype: Datatype::F32, shape });
        }
    }
    list.sort_by_key(|d| ORDER.iter().position(|n| *n == d.name));
    list
}

/// The model's one input.
pub fn input(model: &Model) -> Declared {
    let shape = model.shape();
    Declared { name: INPUT, datatype: Datatype::F32, shape: vec![shape.rows() as i64, shape.cols() as i64] }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn models() -> Vec<Model> {
        crate::builtin::builtin_models().expect("built-in models").into_iter().map(|f| f.model).collect()
    }

    #[test]
    fn every_output_of_a_step_is_declared_with_its_datatype_and_shape() {
        for model in models() {
            let declared = declared(&model);
            let names: Vec<&str> = declared.iter().map(|d| d.name).collect();
            assert!(names.ends_with(&["expectation", "difference", "fault_score"]), "{}: {names:?}", model.name());
            let order: Vec<usize> = names.iter().filter_map(|n| ORDER.iter().position(|o| o == n)).collect();
            assert!(order.len() == names.len() && order.windows(2).all(|w| w[0] < w[1]), "{names:?}");
            let mut state = RoleState::new(&model);
            for i in 0..3 {
                let frame: Vec<f32> =
                    model.background().iter().enumerate().map(|(j, b)| b + ((i * 7 + j) % 5) as f32 * 0.05).collect();
                let step = crate::filter::step(&model, &state, &frame).expect("step");
                let outputs = of(&model, &step.result);
                let positions: Vec<Option<usize>> = outputs.iter().map(|o| ORDER.iter().position(|n| *n == o.name)).collect();
                assert!(positions.windows(2).all(|w| w[0] < w[1]), "replies in ORDER");
                for o in outputs {
                    let d = declared.iter().find(|d| d.name == o.name).unwrap_or_else(|| panic!("{} undeclared", o.name));
                    assert_eq!((d.datatype, &d.shape), (o.values.datatype(), &o.shape), "{}: {}", model.name(), o.name);
                    let elements: i64 = o.shape.iter().product();
                    let held = if o.values.datatype() == Datatype::I64 { 1 } else { o.values.floats().len() as i64 };
                    assert_eq!(elements, held, "{}: {} shape and values", model.name(), o.name);
                }
                state = step.state;
            }
        }
    }

    #[test]
    fn the_hand_models_declare_their_tracks_and_the_pair_its_partner() {
        for model in models() {
            let names: Vec<&str> = declared(&model).iter().map(|d| d.name).collect();
            let tracked = matches!(model.role(), Role::Saliency(_) | Role::Pair(_));
            assert_eq!(names.contains(&"track"), tracked, "{}", model.name());
            let pair = matches!(model.role(), Role::Pair(_));
            assert_eq!(names.contains(&"partner_track") && names.contains(&"partner_output"), pair, "{}", model.name());
        }
    }
}
