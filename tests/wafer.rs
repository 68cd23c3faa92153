//! The wafer task end to end on a short generated run.

use expectd::filter::{step, Detector, DetectorLayout, Judge, Model, Role, RoleState, TaskOutput};
use expectd::modelfile::{self, ModelFile, ModelKind};
use expectd::net::{softmax_in_place, Activation, Network};
use expectd::tasks::wafer::eval::{generated, run_stream};
use expectd::tasks::wafer::generator::{generate, FAULT_TYPES, TRACE_LEN};
use expectd::tasks::wafer::operating_point::set_for_stream;
use expectd::tasks::wafer::train::{detector_input, fit_predictor, supervised_model, Budget};
use ndarray::ArrayView1;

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
    let model = supervised_model("wafer", predictor, run.traces.view(), &run.labels, types, &budget).expect("model");
    // A generated wafer model carries its chamber's drift direction, its detector reads the
    // difference across it (one input more), and the file keeps both.
    let Role::Emphasize(role) = model.role() else { panic!("a wafer model emphasises") };
    let (Some(drift), Some(detector)) = (role.drift(), role.detector()) else { panic!("no drift") };
    assert_eq!(drift.len(), TRACE_LEN);
    assert_eq!((detector.net.input_len(), detector.layout), (3 * TRACE_LEN + 1, DetectorLayout::AcrossDrift));
    let bytes = encode(&model);
    assert_eq!(version(&bytes), 4, "an across-drift detector needs format version 4");
    let decoded = modelfile::decode(&bytes).expect("decode");
    assert_eq!(decoded.model, model);
    let mut old_header = bytes.clone();
    old_header[8..10].copy_from_slice(&3u16.to_le_bytes());
    assert!(modelfile::decode(&old_header).is_err(), "a version-3 header cannot hold an across-drift detector");

    // The first trace of a stream is scored against the background; later ones carry an expectation.
    let first = step(&model, &RoleState::new(&model), run.traces.row(0).as_slice().expect("row")).expect("step");
    assert!(first.result.expectation.is_none());
    assert!(expectd::filter::expectation(&model, &first.state).is_some_and(|e| e.len() == TRACE_LEN));
    let second = step(&model, &first.state, run.traces.row(1).as_slice().expect("row")).expect("step");
    assert!(second.result.expectation.is_some());
    assert!(matches!(second.result.output, TaskOutput::Fault { ref probabilities, .. } if probabilities.len() == 5));
    // The step's detector reads what training built, and the reported difference stays |x − e|.
    let expected = second.result.expectation.clone().expect("expectation");
    let mut logits = detector
        .net
        .forward_vec(detector_input(ArrayView1::from(&expected[..]), run.traces.row(1), Some(drift)).as_slice().expect("row"));
    softmax_in_place(&mut logits);
    let TaskOutput::Fault { probabilities, .. } = &second.result.output else { panic!("no fault output") };
    for (a, b) in logits.iter().zip(probabilities) {
        assert!((a - b).abs() < 1e-6, "{logits:?} vs {probabilities:?}");
    }
    let difference = second.result.difference.clone().expect("difference");
    for ((d, x), e) in difference.iter().zip(run.traces.row(1)).zip(&expected) {
        assert!((d - (x - e).abs()).abs() < 1e-6);
    }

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
    let operated = set_for_stream(model.clone(), validation.traces.view(), &validation.labels, 0.05).expect("operating point");
    let verdicts = run_stream(&operated, validation.traces.view(), 0.0).expect("stream");
    let normal: Vec<bool> =
        verdicts.iter().zip(&validation.labels).filter(|(_, l)| l.is_none()).map(|(v, _)| v.flagged).collect();
    let share = normal.iter().filter(|&&f| f).count() as f32 / normal.len() as f32;
    assert!((0.03..=0.07).contains(&share), "flags {share} of the good validation wafers");

    // A version-3 wafer model (a detector of 3n inputs beside its drift direction) still loads
    // and reads the plain [expected, actual, |difference|].
    let net = Network::random(3 * TRACE_LEN, &[(8, Activation::Tanh), (5, Activation::Linear)], 7);
    let plain = Detector { net, layout: DetectorLayout::Plain, ..detector.clone() };
    let older = Model::new(
        model.name(),
        model.input().clone(),
        Role::Emphasize(role.clone().with_judge(Judge::Detector(plain)).expect("plain")),
    )
    .expect("model");
    let bytes = encode(&older);
    assert_eq!(version(&bytes), 3);
    let older = modelfile::decode(&bytes).expect("decode").model;
    let s = step(&older, &first.state, run.traces.row(1).as_slice().expect("row")).expect("step");
    let Role::Emphasize(role) = older.role() else { panic!("a wafer model emphasises") };
    let d = role.detector().expect("a detector");
    let plain: Vec<f32> = [expected.clone(), run.traces.row(1).to_vec(), difference].concat();
    let mut logits = d.net.forward_vec(&plain);
    softmax_in_place(&mut logits);
    assert!(matches!(&s.result.output, TaskOutput::Fault { probabilities, .. }
        if probabilities.iter().zip(&logits).all(|(a, b)| (a - b).abs() < 1e-6)));
}

fn encode(model: &Model) -> Vec<u8> {
    modelfile::encode(&ModelFile { kind: ModelKind::Wafer, model: model.clone() }).expect("encode")
}

fn version(bytes: &[u8]) -> u16 {
    u16::from_le_bytes([bytes[8], bytes[9]])
}
