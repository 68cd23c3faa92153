//! The expectation model: one step's semantics, and the model file format.

use expectd::filter::{
    expectation, step, Axis, Calibration, Deemphasize, Expectation, FrameError, Input, InputRange, Learned, Model, Readout, Role,
    RoleState, Shape, Surprise, TaskNet, TaskOutput,
};
use expectd::modelfile::{self, ModelFile, ModelFileError, ModelKind, FORMAT_VERSION, MAGIC};
use expectd::net::{Activation, Network};

fn task() -> TaskNet {
    TaskNet {
        net: Network::random(6, &[(3, Activation::Tanh), (6, Activation::Logistic)], 1),
        hidden_layers: 1,
        readout: Readout::Gaussian { axes: vec![Axis { name: "x".into(), units: 6, pixels: 3 }] },
    }
}

fn input() -> Input {
    Input::new(Shape::new(2, 3).expect("shape"), InputRange::SIGNED, vec![0.0; 6]).expect("input")
}

/// A small de-emphasising model over a 2×3 frame.
fn small_model(gain: f32) -> Model {
    let head = Network::random(3, &[(6, Activation::Linear)], 2);
    let learned =
        Learned::new(task(), Expectation::TaskHidden { head }, Calibration::from_normal([0.1, 0.2, 0.3, 0.4])).expect("learned");
    let role = Deemphasize::new(learned, gain, Surprise::Last).expect("gain");
    Model::new("small", input(), Role::Deemphasize(role)).expect("model")
}

fn small_file(gain: f32) -> ModelFile {
    ModelFile { kind: ModelKind::Lane, model: small_model(gain) }
}

fn calibration(model: &Model) -> &Calibration {
    match model.role() {
        Role::Deemphasize(d) => d.learned().calibration().expect("calibrated"),
        _ => unreachable!("a de-emphasising model"),
    }
}

const FRAME: [f32; 6] = [0.5, -0.5, 0.9, 0.0, 0.2, -0.8];

#[test]
fn first_frame_has_no_expectation_and_the_second_uses_the_first_prediction() {
    let model = small_model(2.0);
    let first = step(&model, &RoleState::new(&model), &FRAME).expect("valid frame");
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
    assert_eq!(second.result.fault_score, calibration(&model).score(mean));
    assert!(matches!(second.result.output, TaskOutput::Position { ref values, .. } if values.len() == 1));
}

#[test]
fn step_is_pure_and_deterministic() {
    let model = small_model(2.0);
    let state = step(&model, &RoleState::new(&model), &FRAME).expect("valid").state;
    let before = state.clone();
    let a = step(&model, &state, &FRAME).expect("valid");
    let b = step(&model, &state, &FRAME).expect("valid");
    assert_eq!(a, b);
    assert_eq!(state, before);
}

#[test]
fn zero_gain_leaves_the_input_unchanged() {
    let model = small_model(0.0);
    let s1 = step(&model, &RoleState::new(&model), &FRAME).expect("valid");
    let s2 = step(&model, &s1.state, &FRAME).expect("valid");
    assert_eq!(s2.result.filtered.as_deref(), Some(&FRAME[..]));
}

#[test]
fn bad_frames_are_errors() {
    let model = small_model(1.0);
    assert!(matches!(step(&model, &RoleState::new(&model), &FRAME[..5]), Err(FrameError::Length { expected: 6, got: 5, .. })));
    let mut bad = FRAME;
    bad[3] = f32::NAN;
    assert_eq!(step(&model, &RoleState::new(&model), &bad), Err(FrameError::NotFinite { index: 3 }));
    bad[3] = f32::INFINITY;
    assert_eq!(step(&model, &RoleState::new(&model), &bad), Err(FrameError::NotFinite { index: 3 }));
}

#[test]
fn model_files_round_trip_exactly() {
    let file = small_file(1.5);
    let bytes = modelfile::encode(&file).expect("encodes");
    assert_eq!(&bytes[..8], MAGIC);
    assert_eq!(modelfile::decode(&bytes).expect("decodes"), file);
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("nested/small.model");
    modelfile::save(&file, &path).expect("saves");
    assert_eq!(modelfile::load(&path).expect("loads"), file);
}

#[test]
fn damaged_model_files_give_clear_errors_not_panics() {
    let bytes = modelfile::encode(&small_file(1.5)).expect("encodes");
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
fn inconsistent_models_cannot_be_built() {
    let narrow = Input::new(Shape::new(1, 5).expect("shape"), InputRange::SIGNED, vec![0.0; 5]).expect("input");
    let (_, _, role) = small_model(1.0).into_parts();
    assert!(matches!(Model::new("narrow", narrow, role), Err(expectd::filter::ModelError::Width { .. })));
    assert!(Input::new(Shape::new(2, 3).expect("shape"), InputRange::SIGNED, vec![0.0; 5]).is_err(), "background width");
    let head = || Expectation::TaskHidden { head: Network::random(3, &[(6, Activation::Linear)], 2) };
    let learned = Learned::new(task(), head(), None).expect("learned");
    assert!(Deemphasize::new(learned.clone(), f32::NAN, Surprise::Last).is_err());
    assert!(Deemphasize::new(learned, -1.0, Surprise::Last).is_err());
    let predictor = Expectation::Predictor { net: Network::random(5, &[(6, Activation::Linear)], 1) };
    let learned = Learned::new(task(), predictor, None).expect("a predictor's width is the model's to check");
    let role = Role::Deemphasize(Deemphasize::new(learned, 1.0, Surprise::Last).expect("gain"));
    assert!(Model::new("small", input(), role).is_err(), "a predictor of 5 inputs for frames of 6");
    let wide_head = Expectation::TaskHidden { head: Network::random(4, &[(6, Activation::Linear)], 2) };
    assert!(Learned::new(task(), wide_head, None).is_err(), "a head that does not read the hidden width");
}

#[test]
fn the_built_in_cross_model_file_loads() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/cross.model");
    let file = modelfile::load(&path).expect("models/cross.model loads");
    assert_eq!(file.kind, ModelKind::Cross);
    assert_eq!(file.model.shape().len(), 100);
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
            let bytes = modelfile::encode(&small_file(1.0)).expect("encodes");
            let mut damaged = bytes.clone();
            let i = index % damaged.len();
            damaged[i] ^= 1 << bit;
            prop_assert!(modelfile::decode(&damaged).is_err());
        }

        #[test]
        fn any_finite_frame_steps_to_finite_outputs(frame in proptest::collection::vec(-1e3f32..1e3, 6)) {
            let model = small_model(2.0);
            let first = step(&model, &RoleState::new(&model), &frame).expect("valid length");
            let second = step(&model, &first.state, &frame).expect("valid length");
            prop_assert!((0.0..=1.0).contains(&second.result.fault_score));
            prop_assert!(second.result.difference.iter().flatten().all(|v| v.is_finite()));
        }
    }
}

/// Model files of every supported version, written before the roles became types (commit
/// 1638674; version 7 when it was added): each must load to the model it was made from, and
/// today's writer must give back its bytes.
mod fixtures {
    use super::*;
    use expectd::filter::{
        Detector, DetectorLayout, Emphasize, Exchange, Judge, Observe, Pair, PairRule, Saliency, Target, Tracking,
    };

    fn net(inputs: usize, layers: &[(usize, Activation)], seed: u64) -> Network {
        Network::random(inputs, layers, seed)
    }

    fn calibration(values: &[f32]) -> Option<Calibration> {
        Some(Calibration::from_normal(values.iter().copied()).expect("values"))
    }

    fn file(kind: ModelKind, name: &str, input: Input, role: Role) -> ModelFile {
        ModelFile { kind, model: Model::new(name, input, role).expect("a valid model") }
    }

    fn lane_input() -> Input {
        Input::new(Shape::new(2, 3).expect("shape"), InputRange::SIGNED, vec![0.0, 0.1, -0.1, 0.2, 0.0, -0.2]).expect("input")
    }

    fn lane(name: &str, expectation: Expectation, gain: f32, surprise: Surprise) -> ModelFile {
        let task = TaskNet {
            net: net(6, &[(3, Activation::Tanh), (6, Activation::Logistic)], 1),
            hidden_layers: 1,
            readout: Readout::Gaussian { axes: vec![Axis { name: "x".into(), units: 6, pixels: 3 }] },
        };
        let learned = Learned::new(task, expectation, calibration(&[0.1, 0.2, 0.3, 0.4])).expect("learned");
        let role = Deemphasize::new(learned, gain, surprise).expect("de-emphasis");
        file(ModelKind::Lane, name, lane_input(), Role::Deemphasize(role))
    }

    const SPREAD: [f32; 5] = [0.1, 0.2, 0.3, 0.4, 0.5];
    const DRIFT: [f32; 5] = [-0.16709203, 0.32160702, -0.4519142, 0.5482065, -0.60323495];

    fn trace(kind: ModelKind, name: &str, judge: Judge, drift: Option<&[f32]>) -> ModelFile {
        let input =
            Input::new(Shape::new(1, 5).expect("shape"), InputRange { low: -2.5, high: 3.0 }, vec![0.1, 0.2, 0.3, 0.2, 0.1])
                .expect("input");
        let predictor = net(5, &[(2, Activation::Linear), (5, Activation::Linear)], 6);
        let role = Emphasize::new(predictor, judge, Some(SPREAD.to_vec()), drift.map(<[f32]>::to_vec)).expect("emphasis");
        file(kind, name, input, Role::Emphasize(role))
    }

    fn detector(layout: DetectorLayout) -> Judge {
        let inputs = if layout == DetectorLayout::AcrossDrift { 16 } else { 15 };
        let net = net(inputs, &[(4, Activation::Tanh), (3, Activation::Linear)], 7);
        Judge::Detector(Detector { net, fault_types: vec!["arc".into(), "sag".into()], layout })
    }

    fn hand_input() -> Input {
        Input::new(Shape::new(4, 5).expect("shape"), InputRange::UNIT, vec![0.0; 20]).expect("input")
    }

    fn target(seed: u64, lost_peak: f32) -> Target {
        let axis = |name: &str, n| Axis { name: name.into(), units: n, pixels: n };
        let task = TaskNet {
            net: net(20, &[(3, Activation::Tanh), (9, Activation::Logistic)], seed),
            hidden_layers: 1,
            readout: Readout::Gaussian { axes: vec![axis("x", 5), axis("y", 4)] },
        };
        let saliency = Saliency { radius: 1.5, core: 0.4, max_radius: 2.5, growth: 0.5, lost_peak };
        Target::new(task, saliency, calibration(&[0.01, 0.02, 0.04])).expect("target")
    }

    fn pair(name: &str, exchange: Exchange, shared: f32) -> ModelFile {
        let rule = PairRule { edge: 1.0, same_blob: 1.0, exclusion_fit: 0.1, apart: 1.5, exclusion_frames: 2, exchange, shared };
        let pair = Pair::new(target(11, 0.2), target(12, 0.3), "partner", rule).expect("pair");
        file(ModelKind::Hand, name, hand_input(), Role::Pair(Box::new(pair)))
    }

    /// Each fixture's file name, format version and the model it was made from.
    fn made_from() -> Vec<(&'static str, u16, ModelFile)> {
        let head = || Expectation::TaskHidden { head: net(3, &[(6, Activation::Linear)], 2) };
        let predictor = Expectation::Predictor { net: net(6, &[(6, Activation::Linear)], 3) };
        let calibrated = || Judge::Calibrated(calibration(&[0.2, 1.0, 3.0]));
        let observe = {
            let task = TaskNet {
                net: net(6, &[(4, Activation::Tanh), (3, Activation::Linear)], 4),
                hidden_layers: 1,
                readout: Readout::Classes { labels: vec!["a".into(), "b".into(), "c".into()] },
            };
            let head = Expectation::TaskHidden { head: net(4, &[(6, Activation::Linear)], 5) };
            let learned = Learned::new(task, head, calibration(&[0.05, 0.5])).expect("learned");
            let input = Input::new(Shape::new(2, 3).expect("shape"), InputRange::UNIT, vec![0.5; 6]).expect("input");
            file(ModelKind::Cross, "v1-observe", input, Role::Observe(Observe::new(learned)))
        };
        vec![
            ("v1-deemphasize", 1, lane("v1-deemphasize", head(), 1.5, Surprise::Last)),
            ("v1-deemphasize-predictor", 1, lane("v1-deemphasize-predictor", predictor, 0.5, Surprise::Last)),
            ("v1-observe", 1, observe),
            ("v1-emphasize-calibrated", 1, trace(ModelKind::Trace, "v1-emphasize-calibrated", calibrated(), None)),
            ("v1-emphasize-detector", 1, trace(ModelKind::Trace, "v1-emphasize-detector", detector(DetectorLayout::Plain), None)),
            ("v1-saliency", 1, file(ModelKind::Hand, "v1-saliency", hand_input(), Role::Saliency(target(10, 0.25)))),
            ("v2-deemphasize-last-two", 2, lane("v2-deemphasize-last-two", head(), 2.0, Surprise::LastTwo { darker: 2.0 })),
            (
                "v3-emphasize-drift-calibrated",
                3,
                trace(ModelKind::Trace, "v3-emphasize-drift-calibrated", calibrated(), Some(&DRIFT)),
            ),
            (
                "v3-emphasize-drift",
                3,
                trace(ModelKind::Trace, "v3-emphasize-drift", detector(DetectorLayout::Plain), Some(&DRIFT)),
            ),
            (
                "v4-emphasize-across-drift",
                4,
                trace(ModelKind::Wafer, "wafer-v4", detector(DetectorLayout::AcrossDrift), Some(&DRIFT)),
            ),
            ("v5-pair", 5, pair("v5-pair", Exchange::Frames { by: 1.0, frames: 3 }, 0.0)),
            ("v6-pair", 6, pair("v6-pair", Exchange::Depth { margin: 0.5, depth: 4, jump: 2 }, 1.0)),
            (
                "v7-emphasize-tracked",
                7,
                trace(
                    ModelKind::Trace,
                    "v7-emphasize-tracked",
                    Judge::Tracked(Tracking::new(-0.5, 0.75, 0.2, 0.001).expect("tracking")),
                    None,
                ),
            ),
        ]
    }

    fn fixture(name: &str) -> Vec<u8> {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/models").join(format!("{name}.model"));
        std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    }

    #[test]
    fn every_fixture_loads_to_the_model_it_was_made_from_and_is_written_back_byte_for_byte() {
        let all = made_from();
        assert_eq!(
            all.iter().map(|(_, v, _)| *v).collect::<std::collections::BTreeSet<_>>(),
            (1..=FORMAT_VERSION).collect(),
            "a fixture of every supported version"
        );
        for (name, version, want) in all {
            let bytes = fixture(name);
            assert_eq!(u16::from_le_bytes([bytes[8], bytes[9]]), version, "{name}");
            assert_eq!(modelfile::decode(&bytes).unwrap_or_else(|e| panic!("{name}: {e}")), want, "{name}");
            assert!(modelfile::encode(&want).expect("encodes") == bytes, "{name}: today's writer changed the bytes");
        }
    }

    #[test]
    fn an_unknown_version_is_a_clear_error() {
        let bytes = fixture("v1-observe");
        for found in [0, FORMAT_VERSION + 1, u16::MAX] {
            let mut other = bytes.clone();
            other[8..10].copy_from_slice(&found.to_le_bytes());
            let err = modelfile::decode(&other).expect_err("an unknown version");
            assert!(matches!(err, ModelFileError::Version { found: f } if f == found), "{err}");
            assert!(err.to_string().contains(&format!("version {found} is not supported")), "{err}");
        }
    }

    #[test]
    fn a_version_3_header_refuses_an_across_drift_detector_that_version_4_reads() {
        let mut bytes = fixture("v4-emphasize-across-drift");
        bytes[8..10].copy_from_slice(&3u16.to_le_bytes());
        let err = modelfile::decode(&bytes).expect_err("version 3 reads the plain layout only");
        assert!(matches!(err, ModelFileError::Invalid(expectd::filter::ModelError::Width { .. })), "{err}");
    }
}
