//! The wafer task end to end on a short generated run.

use expectd::filter::{step, Role, StreamState, TaskOutput};
use expectd::modelfile;
use expectd::tasks::wafer::eval::{generated, run_stream};
use expectd::tasks::wafer::generator::{generate, FAULT_TYPES, TRACE_LEN};
use expectd::tasks::wafer::operating_point::set_for_stream;
use expectd::tasks::wafer::train::{fit_predictor, supervised_model, Budget};

fn small_budget(seed: u64) -> Budget {
    Budget { max_epochs: 60, ..Budget::new(seed) }
}

#[test]
fn expectation_has_fewer_false_detections_than_the_no_state_net() {
    let (methods, confusion) = generated(1, 2000, 1000, Some(0.01), &Budget::new(1)).expect("runs");
    let faulty: usize = confusion.iter().flatten().sum();
    assert_eq!(faulty, methods["expectation"].faulty, "every faulty test wafer is in the confusion table");
    let expectation = methods["expectation"];
    let no_state = methods["no_state"];
    assert!(expectation.false_detection < no_state.false_detection, "expectation {expectation:?} vs no state {no_state:?}");
    assert!(expectation.detection > 0.6, "expectation detects {}", expectation.detection);
    for name in ["perceptron", "last_good"] {
        assert!(methods.contains_key(name), "{name} missing");
    }
}

#[test]
fn a_wafer_model_round_trips_and_types_faults_through_the_step() {
    let run = generate(1200, 4);
    let budget = small_budget(4);
    let predictor = fit_predictor(run.traces.view(), Some(&run.labels), &budget).expect("predictor");
    let types = FAULT_TYPES.iter().map(|s| s.to_string()).collect();
    let model =
        supervised_model("wafer", expectd::filter::ModelKind::Wafer, predictor, run.traces.view(), &run.labels, types, &budget)
            .expect("model");
    // A generated wafer model carries its chamber's drift direction, and the file keeps it.
    assert!(matches!(&model.role, Role::Emphasize { drift: Some(d), .. } if d.len() == TRACE_LEN));
    let bytes = modelfile::encode(&model).expect("encode");
    assert_eq!(u16::from_le_bytes([bytes[8], bytes[9]]), 3, "a drift direction needs format version 3");
    let decoded = modelfile::decode(&bytes).expect("decode");
    assert_eq!(decoded, model);

    // The first trace of a stream is scored against the background; later ones carry an expectation.
    let first = step(&model, &StreamState::default(), run.traces.row(0).as_slice().expect("row")).expect("step");
    assert!(first.result.expectation.is_none());
    assert!(expectd::filter::expectation(&model, &first.state).is_some_and(|e| e.len() == TRACE_LEN));
    let second = step(&model, &first.state, run.traces.row(1).as_slice().expect("row")).expect("step");
    assert!(second.result.expectation.is_some());
    assert!(matches!(second.result.output, TaskOutput::Fault { ref probabilities, .. } if probabilities.len() == 5));

    // Bad frames are errors, not panics, and leave the caller's state as it was.
    assert!(step(&model, &first.state, &[0.0; 3]).is_err());
    let mut bad = run.traces.row(1).to_vec();
    bad[7] = f32::NAN;
    assert!(step(&model, &first.state, &bad).is_err());

    let test = generate(400, 99);
    let verdicts = run_stream(&model, test.traces.view(), 0.0).expect("stream");
    let flagged_faults = verdicts.iter().zip(&test.labels).filter(|(v, l)| v.flagged && l.is_some()).count();
    let faults = test.labels.iter().filter(|l| l.is_some()).count();
    assert!(flagged_faults * 2 > faults, "{flagged_faults} of {faults} faults flagged");

    // Set to flag 5% of the good validation wafers, it does so (give or take the feed policy).
    let validation = generate(800, 5);
    let mut operated = model.clone();
    set_for_stream(&mut operated, validation.traces.view(), &validation.labels, 0.05).expect("operating point");
    let verdicts = run_stream(&operated, validation.traces.view(), 0.0).expect("stream");
    let normal: Vec<bool> =
        verdicts.iter().zip(&validation.labels).filter(|(_, l)| l.is_none()).map(|(v, _)| v.flagged).collect();
    let share = normal.iter().filter(|&&f| f).count() as f32 / normal.len() as f32;
    assert!((0.03..=0.07).contains(&share), "flags {share} of the good validation wafers");
}
