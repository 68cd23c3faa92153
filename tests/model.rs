//! The expectation model: one step's semantics, and the model file format.

use expectd::filter::{
    expectation, step, Axis, Calibration, Expectation, FrameError, InputRange, Model, ModelKind, Readout, Role, Shape,
    StreamState, Surprise, TaskNet, TaskOutput,
};
use expectd::modelfile::{self, ModelFileError, FORMAT_VERSION, MAGIC};
use expectd::net::{Activation, Network};

/// A small de-emphasising model over a 2×3 frame.
fn small_model(gain: f32) -> Model {
    let net = Network::random(6, &[(3, Activation::Tanh), (6, Activation::Logistic)], 1);
    let head = Network::random(3, &[(6, Activation::Linear)], 2);
    Model {
        name: "small".into(),
        kind: ModelKind::Lane,
        shape: Shape::new(2, 3).expect("shape"),
        range: InputRange::SIGNED,
        task: Some(TaskNet {
            net,
            hidden_layers: 1,
            readout: Readout::Gaussian { axes: vec![Axis { name: "x".into(), units: 6, pixels: 3 }] },
        }),
        expectation: Expectation::TaskHidden { head },
        role: Role::Deemphasize { gain, surprise: Surprise::Last },
        background: vec![0.0; 6],
        calibration: Calibration::from_normal([0.1, 0.2, 0.3, 0.4]),
    }
}

const FRAME: [f32; 6] = [0.5, -0.5, 0.9, 0.0, 0.2, -0.8];

#[test]
fn first_frame_has_no_expectation_and_the_second_uses_the_first_prediction() {
    let model = small_model(2.0);
    let first = step(&model, &StreamState::default(), &FRAME).expect("valid frame");
    assert!(first.result.expectation.is_none() && first.result.difference.is_none() && first.result.filtered.is_none());
    assert_eq!(first.result.fault_score, 0.0);
    let predicted = expectation(&model, &first.state).expect("a prediction for the next frame");

    let second = step(&model, &first.state, &FRAME).expect("valid frame");
    assert_eq!(second.result.expectation.as_deref(), Some(&predicted[..]));
    let difference = second.result.difference.clone().expect("difference");
    let filtered = second.result.filtered.clone().expect("filtered");
    for i in 0..6 {
        assert!((difference[i] - (FRAME[i] - predicted[i]).abs()).abs() < 1e-6);
        let pull = (2.0 * difference[i]).min(1.0);
        assert!((filtered[i] - (FRAME[i] + pull * (0.0 - FRAME[i]))).abs() < 1e-6);
    }
    let mean = difference.iter().sum::<f32>() / 6.0;
    assert_eq!(second.result.fault_score, model.calibration.as_ref().expect("calibrated").score(mean));
    assert!(matches!(second.result.output, TaskOutput::Position { ref values, .. } if values.len() == 1));
}

#[test]
fn step_is_pure_and_deterministic() {
    let model = small_model(2.0);
    let state = step(&model, &StreamState::default(), &FRAME).expect("valid").state;
    let before = state.clone();
    let a = step(&model, &state, &FRAME).expect("valid");
    let b = step(&model, &state, &FRAME).expect("valid");
    assert_eq!(a, b);
    assert_eq!(state, before);
}

#[test]
fn zero_gain_leaves_the_input_unchanged() {
    let model = small_model(0.0);
    let s1 = step(&model, &StreamState::default(), &FRAME).expect("valid");
    let s2 = step(&model, &s1.state, &FRAME).expect("valid");
    assert_eq!(s2.result.filtered.as_deref(), Some(&FRAME[..]));
}

#[test]
fn bad_frames_are_errors() {
    let model = small_model(1.0);
    assert!(matches!(step(&model, &StreamState::default(), &FRAME[..5]), Err(FrameError::Length { expected: 6, got: 5, .. })));
    let mut bad = FRAME;
    bad[3] = f32::NAN;
    assert_eq!(step(&model, &StreamState::default(), &bad), Err(FrameError::NotFinite { index: 3 }));
    bad[3] = f32::INFINITY;
    assert_eq!(step(&model, &StreamState::default(), &bad), Err(FrameError::NotFinite { index: 3 }));
}

#[test]
fn model_files_round_trip_exactly() {
    let model = small_model(1.5);
    let bytes = modelfile::encode(&model).expect("encodes");
    assert_eq!(&bytes[..8], MAGIC);
    assert_eq!(modelfile::decode(&bytes).expect("decodes"), model);
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("nested/small.model");
    modelfile::save(&model, &path).expect("saves");
    assert_eq!(modelfile::load(&path).expect("loads"), model);
}

#[test]
fn damaged_model_files_give_clear_errors_not_panics() {
    let bytes = modelfile::encode(&small_model(1.5)).expect("encodes");
    assert!(matches!(modelfile::decode(b"not a model"), Err(ModelFileError::BadMagic)));

    let mut newer = bytes.clone();
    newer[8..10].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
    let err = modelfile::decode(&newer).expect_err("newer version");
    assert!(matches!(err, ModelFileError::Version { found } if found == FORMAT_VERSION + 1), "{err}");
    // Any other supported version in the header is damage too: a file is always written in the
    // oldest version that holds its model (version 1 here), and the checksum covers only the body.
    for version in 2..=FORMAT_VERSION {
        let mut relabelled = bytes.clone();
        relabelled[8..10].copy_from_slice(&version.to_le_bytes());
        assert!(modelfile::decode(&relabelled).is_err(), "a version-1 body under a version-{version} header");
    }

    let mut flipped = bytes.clone();
    let last = flipped.len() - 1;
    flipped[last] ^= 0x40;
    assert!(matches!(modelfile::decode(&flipped), Err(ModelFileError::Checksum)));

    // Header shape disagrees with the body: kind name "lane" is 4 bytes, rows follow it.
    let mut reshaped = bytes.clone();
    reshaped[15..19].copy_from_slice(&3u32.to_le_bytes());
    assert!(matches!(modelfile::decode(&reshaped), Err(ModelFileError::HeaderMismatch { .. })));

    // Every truncation is an error.
    for len in 0..bytes.len() {
        assert!(modelfile::decode(&bytes[..len]).is_err(), "truncated to {len} bytes decoded");
    }
    assert!(matches!(modelfile::load(std::path::Path::new("/nonexistent/x.model")), Err(ModelFileError::Io { .. })));
    // A damaged file on disk is named in its error.
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("broken.model");
    std::fs::write(&path, &flipped).expect("write");
    let err = modelfile::load(&path).expect_err("corrupt");
    assert!(err.to_string().contains("broken.model"), "{err}");
    assert!(matches!(err, ModelFileError::InFile { source, .. } if matches!(*source, ModelFileError::Checksum)));
}

#[test]
fn inconsistent_models_are_refused() {
    let mut model = small_model(1.0);
    model.background.pop();
    assert!(model.validate().is_err());
    assert!(modelfile::encode(&model).is_err());
    let mut model = small_model(1.0);
    model.role = Role::Deemphasize { gain: f32::NAN, surprise: Surprise::Last };
    assert!(model.validate().is_err());
    let mut model = small_model(1.0);
    model.expectation = Expectation::Predictor { net: Network::random(5, &[(6, Activation::Linear)], 1) };
    assert!(model.validate().is_err());
}

#[test]
fn the_built_in_cross_model_file_loads() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/cross.model");
    let model = modelfile::load(&path).expect("models/cross.model loads");
    assert_eq!(model.kind, ModelKind::Cross);
    assert_eq!(model.shape.len(), 100);
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn decoding_arbitrary_bytes_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            let _ = modelfile::decode(&bytes);
        }

        #[test]
        fn corrupting_any_byte_of_a_model_file_is_an_error(index in 0usize..10_000, bit in 0u8..8) {
            let bytes = modelfile::encode(&small_model(1.0)).expect("encodes");
            let mut damaged = bytes.clone();
            let i = index % damaged.len();
            damaged[i] ^= 1 << bit;
            prop_assert!(modelfile::decode(&damaged).is_err());
        }

        #[test]
        fn any_finite_frame_steps_to_finite_outputs(frame in proptest::collection::vec(-1e3f32..1e3, 6)) {
            let model = small_model(2.0);
            let first = step(&model, &StreamState::default(), &frame).expect("valid length");
            let second = step(&model, &first.state, &frame).expect("valid length");
            prop_assert!((0.0..=1.0).contains(&second.result.fault_score));
            prop_assert!(second.result.difference.iter().flatten().all(|v| v.is_finite()));
        }
    }
}
