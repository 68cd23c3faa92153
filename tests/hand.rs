//! Hand tracking (paper §3.3, Table 1) on small sizes: the expectation beats the bare network,
//! tracking both hands re-acquires by exclusion and exchanges swapped tracks, user frames load and
//! score, the served model survives its file format.

use expectd::dataset::pixel_to_fraction;
use expectd::filter::{
    exclusion_search, step, Exchange, Model, Pair, PairRule, PairState, Role, RoleOutput, RoleState, SaliencyState, TaskOutput,
    Track,
};
use expectd::modelfile::{self, ModelFile, ModelKind};
use expectd::report::write_grey_png;
use expectd::tasks::hand::eval::{classify, judge, score, test_sequences, EvalSize, Found, Scored};
use expectd::tasks::hand::scene::{generate, Hand, Motion, Sequence, SIDE};
use expectd::tasks::hand::track::{pair_model, track_both, Method, PAIR_RULE};
use expectd::tasks::hand::train::{synthetic_model, synthetic_pair, TrainSize};
use expectd::tasks::hand::user;

/// One short seed: small training set, four hard test sequences of 300 frames.
const SEED: u64 = 1;
const SMALL: TrainSize = TrainSize { sequences: 8, frames: 200, max_epochs: 40 };

#[test]
fn expectation_beats_the_bare_network_for_both_hands() {
    let size = EvalSize { train: SMALL, test_sets: 4, test_frames: 300 };
    let tests = test_sequences(SEED, size);
    let models = Hand::BOTH.map(|hand| synthetic_model(hand, SMALL, SEED).expect("trains"));
    let pair = pair_model("hands", &models[1], &models[0]).expect("joins");
    // Frames on the target, per hand: one hand at a time, and both hands at once (the served pair).
    let single = |method| {
        let mut on = [0usize; 2];
        for seq in &tests {
            for (k, hand) in Hand::BOTH.into_iter().enumerate() {
                on[k] += score(&models[k], method, &Scored::synthetic(seq, hand), hand).expect("scores").0.on(hand);
            }
        }
        on
    };
    let mut joint = [0usize; 2];
    for seq in &tests {
        let both = track_both(&pair, &seq.frames, [seq.left[0], seq.right[0]]).expect("tracks");
        for (k, hand) in Hand::BOTH.into_iter().enumerate() {
            joint[k] += judge(&models[k], &both[k], &Scored::synthetic(seq, hand), hand).0.on(hand);
        }
    }
    let (bare, expectation) = (single(Method::None), single(Method::Expectation));
    for (k, hand) in Hand::BOTH.into_iter().enumerate() {
        let name = hand.name();
        assert!(expectation[k] > bare[k], "{name} hand: expectation {} vs none {} of 1200 frames", expectation[k], bare[k]);
        assert!(joint[k] > bare[k], "{name} hand: both hands at once {} vs none {} of 1200 frames", joint[k], bare[k]);
    }
    exclusion_finds_the_target_once_the_other_hand_is_gone(&models, &tests[0]);
    swapped_tracks_are_exchanged(&pair, &tests[0]);
    a_jump_from_a_shared_blob_keeps_the_tracks_in_side_order(&pair, &tests[0]);
}

/// Both tracks started on the wrong hands (crossed, while the hands are not) follow those hands
/// until their crossing's summed depth reaches the rule's, then are exchanged. Jumps across add
/// nothing here, so that the exchange is due when the depth alone says (with them it comes
/// earlier, whenever a lost track re-acquires its hand across the other).
fn swapped_tracks_are_exchanged(pair: &Model, seq: &Sequence) {
    let Exchange::Depth { margin, depth, .. } = PAIR_RULE.exchange else { panic!("the served rule sums the crossing's depth") };
    let pair = with_rule(pair, |rule| PairRule { exchange: Exchange::Depth { margin, depth, jump: 0 }, ..rule });
    assert!(seq.right[0].0 - seq.left[0].0 > margin + 6.0, "the test needs the hands well apart at the start");
    // When the exchange is due if the tracks follow the hands exactly: they lag a little, so the
    // windows keep a few frames' distance from it.
    let mut sum = 0;
    let due = (0..seq.len())
        .position(|t| {
            sum += (seq.right[t].0 - seq.left[t].0 - margin).max(0.0).round() as u32;
            sum >= depth
        })
        .expect("the hands stay apart long enough");
    let both = track_both(&pair, &seq.frames, [seq.right[0], seq.left[0]]).expect("tracks");
    for (k, hand) in Hand::BOTH.into_iter().enumerate() {
        let data = Scored::synthetic(seq, hand);
        let on = |frames: std::ops::Range<usize>| {
            let n = frames.len();
            let hits = frames
                .filter(|&t| classify((both[k][t].x, both[k][t].y), data.target[t], data.other[t]) == Found::Target)
                .count();
            (hits, n)
        };
        let (before, after) = (on(0..due.saturating_sub(3)), on(due + 5..due + 45));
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
        let Role::Saliency(own) = model.role() else { panic!("a hand model has the saliency role") };
        let saliency = own.saliency();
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
                let found = exclusion_search(own, model.input(), frame, search.unwrap_or(&nowhere)).expect("a position readout");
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

/// The right track started on the left hand beside the left track (one blob for both): one of the
/// two soon jumps to the free right hand by exclusion, and whichever it is, the find goes to the
/// right track. Without the side order the left track's jump would leave the two crossed (on this
/// seed it does: 21 of 30 frames on each hand).
fn a_jump_from_a_shared_blob_keeps_the_tracks_in_side_order(pair: &Model, seq: &Sequence) {
    let on_both = |pair: &Model| {
        let start = (seq.left[0].0 + 0.6 * PAIR_RULE.shared, seq.left[0].1);
        let both = track_both(pair, &seq.frames[..40], [seq.left[0], start]).expect("tracks");
        let mut hits = [0; 2];
        for (k, hand) in Hand::BOTH.into_iter().enumerate() {
            let data = Scored::synthetic(seq, hand);
            hits[k] = (10..40)
                .filter(|&t| classify((both[k][t].x, both[k][t].y), data.target[t], data.other[t]) == Found::Target)
                .count();
        }
        hits
    };
    let unordered = with_rule(pair, |rule| PairRule { shared: 0.0, ..rule });
    let (with, without) = (on_both(pair), on_both(&unordered));
    eprintln!("frames 10..40 on the targets (left, right): side order {with:?}, without {without:?}");
    assert!(with.iter().all(|&n| n >= 27), "both tracks on their hands: {with:?}");
}

/// `pair` with its rule changed by `change`.
fn with_rule(pair: &Model, change: impl FnOnce(PairRule) -> PairRule) -> Model {
    let Role::Pair(p) = pair.role() else { panic!("a pair model") };
    let changed = Pair::new(p.first().clone(), p.partner().clone(), p.partner_name(), change(*p.rule())).expect("a valid rule");
    Model::new(pair.name(), pair.input().clone(), Role::Pair(Box::new(changed))).expect("the same input")
}

/// `model` through its file and back.
fn through_its_file(model: &Model) -> (u16, Model) {
    let bytes = modelfile::encode(&ModelFile { kind: ModelKind::Hand, model: model.clone() }).expect("encodes");
    (u16::from_le_bytes([bytes[8], bytes[9]]), modelfile::decode(&bytes).expect("decodes").model)
}

#[test]
fn a_crossing_counts_by_its_depth_beyond_the_margin_until_the_tracks_are_in_order() {
    let t = |x, y| Some(Track { x, y, radius: 9.0 });
    // The pair's first target is the right hand, its partner the left.
    let Exchange::Depth { margin, depth, .. } = PAIR_RULE.exchange else { panic!("the served rule sums the crossing's depth") };
    assert_eq!(PAIR_RULE.crossing(5, t(10.0, 40.0), t(10.0 + margin + 20.0, 20.0)), 25, "a deep crossing counts fast");
    assert_eq!(PAIR_RULE.crossing(5, t(10.0, 20.0), t(10.0 + margin - 0.5, 20.0)), 5, "a shallow one holds the count");
    assert_eq!(PAIR_RULE.crossing(5, t(40.0, 20.0), t(10.0, 20.0)), 0, "in order again");
    assert_eq!(PAIR_RULE.crossing(5, None, t(40.0, 20.0)), 0);
    // The version-5 rule: frames in a row beyond a depth.
    let frames = PairRule { exchange: Exchange::Frames { by: 12.0, frames: 20 }, ..PAIR_RULE };
    assert_eq!(frames.crossing(5, t(10.0, 40.0), t(22.5, 20.0)), 6);
    assert_eq!(frames.crossing(5, t(10.0, 40.0), t(21.5, 20.0)), 0);
    assert!(depth > 0 && PAIR_RULE.shared > 0.0, "the served rule exchanges and orders");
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
    assert_eq!(through_its_file(&model), (1, model.clone()));
    let Role::Saliency(target) = model.role() else { panic!("hand model has the saliency role") };
    let saliency = target.saliency();
    let frame = vec![0.5f32; SIDE * SIDE];
    let state = RoleState::Saliency(SaliencyState { track: Some(Track { x: 10.0, y: 20.0, radius: saliency.radius }) });
    let stepped = step(&model, &state, &frame).expect("steps");
    let filtered = stepped.result.filtered.expect("saliency filters");
    assert_eq!(filtered[20 * SIDE + 10], 0.5, "the circle's centre is untouched");
    let rim = filtered[20 * SIDE + 10 + (0.5 * (1.0 + saliency.core) * saliency.radius) as usize];
    assert!(rim > 0.0 && rim < 0.5, "between the core and the edge inputs fade to the background: {rim}");
    assert_eq!(filtered[40 * SIDE + 40], 0.0, "outside goes to the background");
    assert!(matches!(stepped.result.output, TaskOutput::Position { ref values, .. } if values.len() == 2));
    assert!(matches!(stepped.state, RoleState::Saliency(SaliencyState { track: Some(_) })));
    assert!(matches!(stepped.result.role, RoleOutput::Saliency { track: Some(_) }));
}

#[test]
fn the_served_pair_tracks_both_hands_and_survives_its_file() {
    let tiny = TrainSize { sequences: 2, frames: 60, max_epochs: 3 };
    let pair = synthetic_pair("hands", tiny, 2).expect("trains");
    assert_eq!(through_its_file(&pair), (6, pair.clone()), "the served pair rule needs format version 6");
    // The version-5 rule (frames in a row, no side order) is still written, and read, as version 5.
    let older = with_rule(&pair, |rule| PairRule { exchange: Exchange::Frames { by: 12.0, frames: 20 }, shared: 0.0, ..rule });
    assert_eq!(through_its_file(&older), (5, older.clone()), "the previous rule fits version 5");
    let Role::Pair(p) = pair.role() else { panic!("the served hand model is a pair") };
    let left = synthetic_model(Hand::Left, tiny, 2).expect("trains");
    let Role::Saliency(left_target) = left.role() else { panic!("a hand model has the saliency role") };
    assert_eq!((p.partner(), p.partner_name()), (left_target, left.name()), "the partner is the left hand's target");
    // Two blobs far apart, the tracks on them: each region keeps its own blob, the reply's mask
    // keeps both, and the state carries both tracks.
    let blob = |x: f32, y: f32, col: f32, row: f32| if (col - x).hypot(row - y) <= 3.0 { 0.8 } else { 0.0 };
    let frame: Vec<f32> = (0..SIDE * SIDE)
        .map(|i| {
            let (col, row) = ((i % SIDE) as f32, (i / SIDE) as f32);
            blob(34.0, 30.0, col, row) + blob(12.0, 30.0, col, row)
        })
        .collect();
    let track = |x, y| Some(Track { x, y, radius: p.first().saliency().radius });
    let state = RoleState::Pair(PairState { first: track(34.0, 30.0), partner: track(12.0, 30.0), ..PairState::default() });
    let stepped = step(&pair, &state, &frame).expect("steps");
    let mask = stepped.result.expectation.as_deref().expect("the regions");
    assert_eq!((mask[30 * SIDE + 34], mask[30 * SIDE + 12], mask[5 * SIDE + 24]), (1.0, 1.0, 0.0));
    let RoleOutput::Pair(joint) = &stepped.result.role else { panic!("a pair's output") };
    assert!(matches!(joint.partner.output, TaskOutput::Position { ref values, .. } if values.len() == 2));
    let RoleState::Pair(after) = stepped.state else { panic!("the pair state") };
    assert_eq!((after.first, after.partner), (joint.track, joint.partner.track));
    let (right, left) = (after.first.expect("a track"), after.partner.expect("a track"));
    assert!(right.x > 24.0 && left.x < 24.0, "each track stays on its side: right {right:?}, left {left:?}");
    // A new stream: the two tracks start on different blobs.
    let fresh = step(&pair, &RoleState::new(&pair), &frame).expect("steps");
    let RoleState::Pair(PairState { first: Some(a), partner: Some(b), .. }) = fresh.state else { panic!("both tracks") };
    assert!((a.x - b.x).hypot(a.y - b.y) > 6.0, "the partner starts away from the first track: {a:?} {b:?}");
}

/// Writes `frames` as PNGs under `dir/frames/` and a labels file with the target's (and the
/// other hand's) centres as fractions of the width and height.
fn write_user_data(dir: &std::path::Path, frames: &[Vec<f32>], target: &[(f32, f32)], other: Option<&[(f32, f32)]>) {
    let mut csv = String::from(if other.is_some() { "frame,x,y,other_x,other_y\n" } else { "frame,x,y\n" });
    let frac = |v: f32| pixel_to_fraction(v, SIDE);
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

#[test]
fn both_hands_labelled_train_the_served_pair_and_score_it_beside_the_one_hand_methods() {
    let (train_dir, test_dir) = (tempfile::tempdir().expect("tempdir"), tempfile::tempdir().expect("tempdir"));
    let (mut frames, mut right, mut left) = (Vec::new(), Vec::new(), Vec::new());
    for (k, motion) in [Motion::Only(Hand::Right), Motion::Only(Hand::Left), Motion::Everything].into_iter().enumerate() {
        let seq = generate(motion, 150, 60 + k as u64);
        frames.extend(seq.frames.clone());
        right.extend_from_slice(&seq.right);
        left.extend_from_slice(&seq.left);
    }
    write_user_data(train_dir.path(), &frames, &right, Some(&left));
    let test = generate(Motion::Everything, 80, 78);
    write_user_data(test_dir.path(), &test.frames, &test.right, Some(&test.left));

    // `train hand --data DIR --hand both`: the served pair, named as the built-in one.
    let pair = user::train_model(train_dir.path(), None, Hand::Right, false, 1, 20).expect("trains");
    assert_eq!(pair.name(), "hands");
    assert!(matches!(pair.role(), Role::Pair(_)));
    let one = user::train_model(train_dir.path(), Some(Hand::Left), Hand::Right, false, 1, 20).expect("trains");
    assert!(matches!(one.role(), Role::Saliency(_)));
    // The left hand's network learnt from other_x,other_y: its whole-frame fit finds the left hand.
    let none_left = score(&one, Method::None, &Scored::synthetic(&test, Hand::Left), Hand::Left).expect("scores").0;
    assert!(none_left.left > none_left.right, "trained on the other hand's labels, it follows it: {none_left:?}");

    let report = user::run(train_dir.path(), test_dir.path(), Hand::Right, false, 1, 20).expect("runs");
    assert_eq!(report.pair_runs, 1);
    for hand in ["left", "right"] {
        for method in ["none", "heuristics", "expectation", "expectation_heuristics", "expectation_both_hands"] {
            let c = report.counts.get(&(method, hand)).unwrap_or_else(|| panic!("{method} {hand} scored"));
            assert_eq!(c.frames(), 80, "{method} {hand}");
        }
    }
    // Without the other hand's labels, only the labelled hand is scored.
    write_user_data(test_dir.path(), &test.frames, &test.right, None);
    let report = user::run(train_dir.path(), test_dir.path(), Hand::Right, false, 1, 20).expect("runs");
    assert_eq!(report.pair_runs, 0);
    assert!(report.counts.keys().all(|(_, hand)| *hand == "right"));
}

#[test]
fn the_second_generator_is_seeded_and_its_labels_are_on_the_hands() {
    use expectd::tasks::hand::video::{self, SIZE};
    let take = video::generate(40, 3);
    assert_eq!(take.frames, video::generate(40, 3).frames, "the same seed gives the same take");
    assert_ne!(take.frames, video::generate(40, 4).frames);
    // Each label sits on a bright hand: brighter than the frame's median.
    for (t, frame) in take.frames.iter().enumerate() {
        let mut sorted = frame.clone();
        sorted.sort_by(f32::total_cmp);
        let median = sorted[sorted.len() / 2];
        for (x, y) in [take.right[t], take.left[t]] {
            let at = frame[y.round() as usize * SIZE + x.round() as usize];
            assert!(at > median + 0.2, "frame {t}: {at} at the hand ({x}, {y}), median {median}");
        }
    }
    // Written as a user's folder, the user path reads both hands back (in 48×48 pixels).
    let dir = tempfile::tempdir().expect("tempdir");
    video::write_folder(dir.path(), &[take]).expect("writes");
    let runs = user::load(dir.path(), true).expect("loads");
    assert_eq!((runs.len(), runs[0].frames.len()), (1, 39), "--raw differences drop the first frame");
    assert!(runs[0].other.iter().all(Option::is_some), "both hands labelled");
}
