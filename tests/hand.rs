//! Hand tracking (paper §3.3, Table 1) on small sizes: the expectation beats the bare network,
//! tracking both hands re-acquires by exclusion and exchanges swapped tracks, user frames load and
//! score, the served model survives its file format.

use expectd::filter::{step, Axis, Model, Readout, Role, StreamState, TaskOutput, Track};
use expectd::report::write_grey_png;
use expectd::tasks::hand::eval::{classify, judge, score, test_sequences, EvalSize, Found, Scored};
use expectd::tasks::hand::scene::{generate, Hand, Motion, Sequence, SIDE};
use expectd::tasks::hand::track::{
    avoidances, exclusion_search, track_both, tracks_crossed, Method, CROSSED_BY, CROSSED_FRAMES, SAME_BLOB,
};
use expectd::tasks::hand::train::{synthetic_model, TrainSize};
use expectd::tasks::hand::user;

/// One short seed: small training set, four hard test sequences of 300 frames.
const SEED: u64 = 1;
const SMALL: TrainSize = TrainSize { sequences: 8, frames: 200, max_epochs: 40 };

#[test]
fn expectation_beats_the_bare_network_for_both_hands() {
    let size = EvalSize { train: SMALL, test_sets: 4, test_frames: 300 };
    let tests = test_sequences(SEED, size);
    let models = Hand::BOTH.map(|hand| synthetic_model(hand, SMALL, SEED).expect("trains"));
    // Frames on the target, per hand, one hand at a time and both hands at once.
    let correct = |method| {
        let mut single = [0usize; 2];
        let mut joint = [0usize; 2];
        for seq in &tests {
            let both = track_both([&models[0], &models[1]], method, &seq.frames, [seq.left[0], seq.right[0]]).expect("tracks");
            for (k, hand) in Hand::BOTH.into_iter().enumerate() {
                let data = Scored::synthetic(seq, hand);
                single[k] += score(&models[k], method, &data, hand).expect("scores").0.on(hand);
                joint[k] += judge(&models[k], &both[k], &data, hand).0.on(hand);
            }
        }
        (single, joint)
    };
    let (bare, _) = correct(Method::None);
    let (expectation, joint) = correct(Method::Expectation);
    for (k, hand) in Hand::BOTH.into_iter().enumerate() {
        let name = hand.name();
        assert!(expectation[k] > bare[k], "{name} hand: expectation {} vs none {} of 1200 frames", expectation[k], bare[k]);
        assert!(joint[k] > bare[k], "{name} hand: both hands at once {} vs none {} of 1200 frames", joint[k], bare[k]);
    }
    exclusion_finds_the_target_once_the_other_hand_is_gone(&models, &tests[0]);
    swapped_tracks_are_exchanged(&models, &tests[0]);
}

/// Both tracks started on the wrong hands (crossed, while the hands are not) follow those hands
/// until they have been crossed for CROSSED_FRAMES frames, then are exchanged.
fn swapped_tracks_are_exchanged(models: &[Model; 2], seq: &Sequence) {
    assert!(seq.right[0].0 - seq.left[0].0 > CROSSED_BY + 6.0, "the test needs the hands well apart at the start");
    let both =
        track_both([&models[0], &models[1]], Method::Expectation, &seq.frames, [seq.right[0], seq.left[0]]).expect("tracks");
    for (k, hand) in Hand::BOTH.into_iter().enumerate() {
        let data = Scored::synthetic(seq, hand);
        let on = |frames: std::ops::Range<usize>| {
            let n = frames.len();
            let hits = frames
                .filter(|&t| classify((both[k][t].x, both[k][t].y), data.target[t], data.other[t]) == Found::Target)
                .count();
            (hits, n)
        };
        let (before, after) = (on(0..CROSSED_FRAMES - 1), on(CROSSED_FRAMES + 5..CROSSED_FRAMES + 45));
        eprintln!("{}: on target {before:?} before the exchange, {after:?} after", hand.name());
        assert!(before.0 < before.1 / 4, "{} hand: the tracks start swapped ({before:?})", hand.name());
        assert!(after.0 * 10 >= after.1 * 9, "{} hand: exchanged back ({after:?})", hand.name());
    }
}

/// The search behind re-acquisition: with the other hand's circle moved to the background the
/// whole-frame network finds its own hand far more often than it does in the whole frame (where
/// it picks either hand), on the frames with the hands at least 16 px apart.
fn exclusion_finds_the_target_once_the_other_hand_is_gone(models: &[Model; 2], seq: &Sequence) {
    for (k, hand) in Hand::BOTH.into_iter().enumerate() {
        let model = &models[k];
        let (Role::Saliency(saliency), Some(Readout::Gaussian { axes })) = (&model.role, model.task.as_ref().map(|t| &t.readout))
        else {
            panic!("a hand model has the saliency role and a Gaussian readout")
        };
        let axes: &[Axis] = axes;
        let data = Scored::synthetic(seq, hand);
        let (mut apart, mut excluded, mut whole) = (0, 0, 0);
        for (t, frame) in seq.frames.iter().enumerate() {
            let (target, other) = (data.target[t], data.other[t].expect("synthetic"));
            if (target.0 - other.0).hypot(target.1 - other.1) < 16.0 {
                continue;
            }
            apart += 1;
            let on_target = |search: Option<&Track>| {
                let nowhere = Track { x: -100.0, y: -100.0, radius: saliency.radius };
                let found = exclusion_search(model, saliency, axes, frame, search.unwrap_or(&nowhere)).expect("searches");
                let found = found.expect("a position readout");
                usize::from(classify((found.x, found.y), target, Some(other)) == Found::Target)
            };
            excluded += on_target(Some(&Track { x: other.0, y: other.1, radius: saliency.radius }));
            whole += on_target(None);
        }
        let name = hand.name();
        eprintln!("{name}: exclusion {excluded}, whole frame {whole} of {apart}");
        assert!(apart > 100, "{name}: {apart} frames with the hands apart");
        assert!(
            excluded as f32 > 0.7 * apart as f32 && excluded > whole + apart / 5,
            "{name} hand: the other hand excluded {excluded}, the whole frame {whole} of {apart} frames on the target"
        );
    }
}

#[test]
fn tracking_both_hands_gives_the_other_hand_up_only_when_apart() {
    let t = |x, y| Some(Track { x, y, radius: 9.0 });
    let [a, b] = avoidances(t(10.0, 20.0), t(24.0, 20.0));
    assert_eq!((a.map(|a| (a.x, a.y)), b.map(|b| (b.x, b.y))), (Some((24.0, 20.0)), Some((10.0, 20.0))));
    assert_eq!(avoidances(t(10.0, 20.0), t(10.0 + 0.9 * SAME_BLOB, 20.0)), [None, None], "one blob: plain circles");
    assert_eq!(avoidances(t(10.0, 20.0), None), [None, None]);
    // Crossed tracks: the left hand's track right of the right hand's by more than CROSSED_BY.
    assert!(tracks_crossed(t(30.0 + CROSSED_BY + 0.5, 20.0), t(30.0, 40.0)));
    assert!(!tracks_crossed(t(30.0 + CROSSED_BY - 0.5, 20.0), t(30.0, 20.0)), "a shallow crossing is a real one");
    assert!(!tracks_crossed(t(10.0, 20.0), t(40.0, 20.0)), "uncrossed");
    assert!(!tracks_crossed(t(40.0, 20.0), None));
}

#[test]
fn distance_rule_prefers_the_nearer_hand() {
    assert_eq!(classify((10.0, 10.0), (12.0, 10.0), Some((30.0, 30.0))), Found::Target);
    assert_eq!(classify((10.0, 10.0), (14.0, 10.0), Some((8.0, 10.0))), Found::Other);
    assert_eq!(classify((10.0, 10.0), (20.0, 10.0), Some((10.0, 20.0))), Found::Neither);
    assert_eq!(classify((10.0, 10.0), (20.0, 10.0), None), Found::Neither);
}

#[test]
fn served_model_fades_the_circle_to_the_background_and_survives_its_file() {
    let model = synthetic_model(Hand::Right, TrainSize { sequences: 2, frames: 60, max_epochs: 3 }, 2).expect("trains");
    let bytes = expectd::modelfile::encode(&model).expect("encodes");
    assert_eq!(expectd::modelfile::decode(&bytes).expect("decodes"), model);
    let Role::Saliency(saliency) = model.role else { panic!("hand model has the saliency role") };
    let frame = vec![0.5f32; SIDE * SIDE];
    let state = StreamState { basis: None, track: Some(Track { x: 10.0, y: 20.0, radius: saliency.radius }) };
    let stepped = step(&model, &state, &frame).expect("steps");
    let filtered = stepped.result.filtered.expect("saliency filters");
    assert_eq!(filtered[20 * SIDE + 10], 0.5, "the circle's centre is untouched");
    let rim = filtered[20 * SIDE + 10 + (0.5 * (1.0 + saliency.core) * saliency.radius) as usize];
    assert!(rim > 0.0 && rim < 0.5, "between the core and the edge inputs fade to the background: {rim}");
    assert_eq!(filtered[40 * SIDE + 40], 0.0, "outside goes to the background");
    assert!(matches!(stepped.result.output, TaskOutput::Position { ref values, .. } if values.len() == 2));
    assert!(stepped.state.track.is_some());
}

/// Writes `frames` as PNGs under `dir/frames/` and a labels file with the target's (and the
/// other hand's) centres as fractions of the width and height.
fn write_user_data(dir: &std::path::Path, frames: &[Vec<f32>], target: &[(f32, f32)], other: Option<&[(f32, f32)]>) {
    let mut csv = String::from(if other.is_some() { "frame,x,y,other_x,other_y\n" } else { "frame,x,y\n" });
    let frac = |v: f32| (v + 0.5) / SIDE as f32;
    for (t, frame) in frames.iter().enumerate() {
        let name = format!("f{t:04}.png");
        write_grey_png(&dir.join("frames").join(&name), frame, SIDE, SIDE, 1).expect("writes png");
        let (x, y) = target[t];
        csv += &format!("{name},{},{}", frac(x), frac(y));
        if let Some(o) = other {
            csv += &format!(",{},{}", frac(o[t].0), frac(o[t].1));
        }
        csv += "\n";
    }
    std::fs::write(dir.join("labels.csv"), csv).expect("writes labels");
}

#[test]
fn user_frames_train_and_score() {
    let (train_dir, test_dir) = (tempfile::tempdir().expect("tempdir"), tempfile::tempdir().expect("tempdir"));
    let mut frames = Vec::new();
    let mut right = Vec::new();
    for k in 0..4 {
        let seq = generate(Motion::Only(Hand::Right), 120, 50 + k);
        frames.extend(seq.frames.clone());
        right.extend_from_slice(&seq.right);
    }
    write_user_data(train_dir.path(), &frames, &right, None);
    let test = generate(Motion::Only(Hand::Right), 80, 77);
    write_user_data(test_dir.path(), &test.frames, &test.right, Some(&test.left));

    let runs = user::load(test_dir.path(), false).expect("loads");
    assert_eq!(runs.len(), 1);
    assert_eq!(runs[0].frames.len(), 80);
    assert!((runs[0].target[5].0 - test.right[5].0).abs() < 1e-3, "labels come back in pixels");

    let report = user::run(train_dir.path(), test_dir.path(), Hand::Right, false, 1, 30).expect("runs");
    let none = report.counts[&("none", "right")];
    assert_eq!(none.frames(), 80);
    assert!(none.right >= 60, "a simple test sequence is mostly found: {none:?}");
    assert!(user::run(train_dir.path(), test_dir.path().join("missing").as_path(), Hand::Right, false, 1, 1).is_err());
}
