use super::*;
use crate::builtin::builtin_models;

fn catalog() -> Catalog {
    Catalog::new(builtin_models().expect("built-in models")).expect("catalog")
}

fn store(max_streams: usize) -> Store {
    Store::new(StoreConfig { max_streams, idle_ttl: Duration::from_secs(3600), compact_after: Duration::ZERO, max_pending: 8 })
}

fn frame(i: usize) -> Vec<f32> {
    (0..100).map(|j| ((i * 31 + j * 7) % 100) as f32 / 100.0).collect()
}

fn id(name: &str) -> StreamId {
    StreamId::parse(name).expect("valid id")
}

#[test]
fn stream_names_are_checked() {
    for good in ["a", "cam-1.left_2~x", "...", ".a", &"x".repeat(MAX_ID_LEN)] {
        assert!(StreamId::parse(good).is_ok(), "{good}");
    }
    for bad in ["", "a b", "a/b", "é", ".", "..", &"x".repeat(MAX_ID_LEN + 1)] {
        assert!(matches!(StreamId::parse(bad), Err(StreamError::BadId { .. })), "{bad}");
    }
}

#[test]
fn a_stream_matches_the_pure_step_frame_by_frame_even_after_compaction() {
    let catalog = catalog();
    let cross = catalog.get("cross").expect("cross");
    let store = store(10);
    let s = id("s");
    let mut state = RoleState::new(&cross.model);
    for i in 0..6 {
        if i == 3 {
            // compact_after is zero: the cached next state is dropped and must be recomputed.
            store.sweep();
        }
        let got = store.submit(&s, cross, None, &frame(i)).expect("frame accepted");
        let want = filter::step(&cross.model, &state, &frame(i)).expect("step");
        assert_eq!(got.result, want.result, "frame {i}");
        assert_eq!(got.seq, i as u64);
        state = want.state;
    }
    assert_eq!(store.summary(&s).map(|x| x.frames_seen), Some(6));
}

#[test]
fn seq_retry_replays_reuse_and_stale_conflict_and_gap_drops_the_expectation() {
    let catalog = catalog();
    let cross = catalog.get("cross").expect("cross");
    let store = store(10);
    let s = id("s");
    store.submit(&s, cross, Some(5), &frame(0)).expect("first");
    let second = store.submit(&s, cross, Some(6), &frame(1)).expect("second");
    assert!(second.result.expectation.is_some() && !second.gap);
    let retry = store.submit(&s, cross, Some(6), &frame(1)).expect("retry");
    assert!(retry.replayed);
    assert_eq!(retry.result, second.result);
    assert_eq!(store.submit(&s, cross, Some(6), &frame(9)).err(), Some(StreamError::SeqReused { seq: 6 }));
    let mut one_bit_off = frame(1);
    one_bit_off[99] = f32::from_bits(one_bit_off[99].to_bits() + 1);
    assert_eq!(store.submit(&s, cross, Some(6), &one_bit_off).err(), Some(StreamError::SeqReused { seq: 6 }));
    assert_eq!(store.submit(&s, cross, Some(4), &frame(2)).err(), Some(StreamError::StaleSeq { seq: 4, last: 6 }));
    let gap = store.submit(&s, cross, Some(9), &frame(2)).expect("gap");
    assert!(gap.gap && gap.result.expectation.is_none());
    assert_eq!(store.summary(&s).map(|x| (x.last_seq, x.frames_seen)), Some((9, 3)));
}

#[test]
fn a_bad_frame_changes_nothing_and_does_not_create_a_stream() {
    let catalog = catalog();
    let cross = catalog.get("cross").expect("cross");
    let store = store(10);
    let s = id("s");
    assert!(matches!(store.submit(&s, cross, None, &[0.5; 99]), Err(StreamError::Frame(_))));
    assert!(store.is_empty() && store.summary(&s).is_none());
    store.submit(&s, cross, None, &frame(0)).expect("first");
    let before = store.last_frame(&s).map(|l| l.result);
    let mut nan = frame(1);
    nan[3] = f32::NAN;
    assert!(matches!(store.submit(&s, cross, None, &nan), Err(StreamError::Frame(FrameError::NotFinite { index: 3 }))));
    assert_eq!(store.last_frame(&s).map(|l| l.result), before);
    assert_eq!(store.summary(&s).map(|x| x.frames_seen), Some(1));
}

#[test]
fn a_frame_whose_step_overflows_is_refused_and_changes_nothing() {
    let catalog = catalog();
    let wafer = catalog.get("wafer").expect("wafer");
    let n = wafer.model.shape().len();
    let store = store(10);
    let s = id("s");
    // Finite, but far outside the model's range: the network's sums overflow.
    let huge = vec![1e38_f32; n];
    let refused = store.submit(&s, wafer, None, &huge).expect_err("first frame");
    assert!(matches!(refused, StreamError::NotFiniteResult { .. }), "{refused:?}");
    assert!(store.is_empty(), "a refused first frame makes no stream");
    let normal = |i: usize| (0..n).map(|j| ((i * 7 + j * 3) % 20) as f32 / 20.0).collect::<Vec<f32>>();
    store.submit(&s, wafer, None, &normal(0)).expect("normal");
    let before = (store.summary(&s), store.last_frame(&s).map(|l| l.result));
    assert!(matches!(store.submit(&s, wafer, None, &huge), Err(StreamError::NotFiniteResult { .. })));
    assert_eq!((store.summary(&s), store.last_frame(&s).map(|l| l.result)), before);
    for i in 1..5 {
        let next = store.submit(&s, wafer, None, &normal(i)).expect("normal");
        assert!(
            next.result.fault_score.is_finite()
                && finite::non_finite_part(&filter::Step { result: next.result, state: RoleState::new(&wafer.model) }).is_none()
        );
    }
}

#[test]
fn capacity_evicts_the_least_recently_used_stream() {
    let catalog = catalog();
    let cross = catalog.get("cross").expect("cross");
    let store = store(3);
    for name in ["a", "b", "c"] {
        store.submit(&id(name), cross, None, &frame(0)).expect("frame");
    }
    store.submit(&id("a"), cross, None, &frame(1)).expect("frame");
    assert!(store.submit(&id("bad"), cross, None, &[0.5; 3]).is_err());
    assert_eq!(
        (store.len(), store.counters().evicted_capacity.load(Ordering::Relaxed)),
        (3, 0),
        "a rejected first frame evicts nothing"
    );
    store.submit(&id("d"), cross, None, &frame(0)).expect("frame");
    assert_eq!(store.len(), 3);
    assert!(store.summary(&id("b")).is_none(), "b was the least recently used");
    assert!(["a", "c", "d"].iter().all(|n| store.summary(&id(n)).is_some()));
    assert_eq!(store.counters().evicted_capacity.load(Ordering::Relaxed), 1);
    let names = |after, prefix, limit| -> Vec<String> {
        store.list(after, prefix, limit).into_iter().map(|s| s.id.as_str().to_string()).collect()
    };
    assert_eq!(names(None, None, 10), ["a", "c", "d"]);
    assert_eq!(names(Some("a"), None, 1), ["c"]);
    assert_eq!(names(None, Some("c"), 10), ["c"]);
    assert_eq!(names(Some("c"), Some("c"), 10), Vec::<String>::new());
}

#[test]
fn idle_streams_are_forgotten_after_the_ttl() {
    let catalog = catalog();
    let cross = catalog.get("cross").expect("cross");
    let store = Store::new(StoreConfig { idle_ttl: Duration::ZERO, ..*store(10).config() });
    store.submit(&id("a"), cross, None, &frame(0)).expect("frame");
    assert_eq!(store.sweep(), 1);
    assert!(store.is_empty());
    assert_eq!(store.counters().evicted_idle.load(Ordering::Relaxed), 1);
}

#[test]
fn a_snapshot_restores_streams_that_continue_as_if_never_stopped() {
    let catalog = catalog();
    let cross = catalog.get("cross").expect("cross");
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("state.snap");
    let (first, uninterrupted) = (store(10), store(10));
    for i in 0..3 {
        for s in [&first, &uninterrupted] {
            s.submit(&id("a"), cross, Some(i), &frame(i as usize)).expect("frame");
        }
    }
    first.submit(&id("b"), cross, None, &frame(7)).expect("frame");
    assert_eq!(first.save_snapshot(&path).expect("save"), 2);
    let restarted = store(10);
    assert_eq!(restarted.load_snapshot(&path, &catalog).expect("load"), SnapshotLoad { restored: 2, dropped: 0 });
    assert_eq!(restarted.summary(&id("a")).map(|s| (s.last_seq, s.frames_seen)), Some((2, 3)));
    let retry = restarted.submit(&id("a"), cross, Some(2), &frame(2)).expect("retry");
    assert!(retry.replayed);
    let next = restarted.submit(&id("a"), cross, Some(3), &frame(3)).expect("next");
    let want = uninterrupted.submit(&id("a"), cross, Some(3), &frame(3)).expect("next");
    assert_eq!(next.result, want.result);

    let mut other_models = builtin_models().expect("models");
    let (name, input, role) = other_models[0].model.clone().into_parts();
    let mut background = input.background().to_vec();
    background[0] += 0.5;
    let input = crate::filter::Input::new(input.shape(), input.range(), background).expect("input");
    other_models[0].model = crate::filter::Model::new(name, input, role).expect("model");
    let replaced = Catalog::new(other_models).expect("catalog");
    assert_eq!(store(10).load_snapshot(&path, &replaced).expect("load"), SnapshotLoad { restored: 0, dropped: 2 });
    std::fs::write(&path, b"EXPSNAP\0\x02\x00\x10\x00\x00\x00").expect("write");
    assert!(matches!(store(10).load_snapshot(&path, &catalog), Err(SnapshotError::Corrupt { .. })));
    // Version 1 held expectations, not their basis: refused, not misread.
    std::fs::write(&path, b"EXPSNAP\0\x01\x00\x00\x00\x00\x00").expect("write");
    assert!(matches!(store(10).load_snapshot(&path, &catalog), Err(SnapshotError::Format { .. })));
}

/// A snapshot of two cross streams, as bytes.
fn two_stream_snapshot(dir: &std::path::Path) -> Vec<u8> {
    let catalog = catalog();
    let cross = catalog.get("cross").expect("cross");
    let path = dir.join("two.snap");
    let store = store(10);
    store.submit(&id("a"), cross, None, &frame(0)).expect("frame");
    store.submit(&id("b"), cross, None, &frame(1)).expect("frame");
    store.save_snapshot(&path).expect("save");
    std::fs::read(&path).expect("read")
}

#[test]
fn a_snapshot_is_read_only_as_far_as_its_bytes_go_and_no_further() {
    let catalog = catalog();
    let dir = tempfile::tempdir().expect("temp dir");
    let good = two_stream_snapshot(dir.path());
    let path = dir.path().join("state.snap");
    let load = |bytes: &[u8]| {
        std::fs::write(&path, bytes).expect("write");
        let store = store(10);
        let result = store.load_snapshot(&path, &catalog);
        assert!(result.is_ok() || store.is_empty(), "a refused snapshot restored streams");
        result
    };
    assert_eq!(load(&good).expect("load"), SnapshotLoad { restored: 2, dropped: 0 });
    // A record length of 0xffffffff is refused before anything is allocated for it.
    let mut huge = good.clone();
    huge[10..14].copy_from_slice(&u32::MAX.to_le_bytes());
    let message = load(&huge).expect_err("huge length").to_string();
    assert!(message.contains("4294967295 bytes, but only") && message.contains("state.snap"), "{message}");
    for trailing in [&b"\0"[..], b"garbage", &good] {
        let mut longer = good.clone();
        longer.extend_from_slice(trailing);
        let message = load(&longer).expect_err("trailing bytes").to_string();
        assert!(message.contains("after the end marker"), "{message}");
    }
    for cut in [11, 14, 18, good.len() / 2, good.len() - 1] {
        assert!(matches!(load(&good[..cut]), Err(SnapshotError::Corrupt { .. })), "cut at {cut}");
    }
}

#[test]
fn a_snapshot_is_written_beside_its_target_and_keeps_the_generation_before() {
    let catalog = catalog();
    let cross = catalog.get("cross").expect("cross");
    let dir = tempfile::tempdir().expect("temp dir");
    // A target whose own name ends in .tmp is not its temp file.
    let path = dir.path().join("x.tmp");
    let first = store(10);
    first.submit(&id("a"), cross, None, &frame(0)).expect("frame");
    first.save_snapshot(&path).expect("first");
    first.submit(&id("b"), cross, None, &frame(1)).expect("frame");
    first.save_snapshot(&path).expect("second");
    let mut names: Vec<String> =
        std::fs::read_dir(dir.path()).expect("dir").map(|e| e.expect("entry").file_name().to_string_lossy().into()).collect();
    names.sort();
    assert_eq!(names, ["x.tmp", "x.tmp.prev"], "no temp file is left");
    let count = |p: &std::path::Path| store_from(p, &catalog).len();
    assert_eq!((count(&path), count(&dir.path().join("x.tmp.prev"))), (2, 1));

    // The newest corrupt: the one before is loaded and the newest moved aside.
    std::fs::write(&path, b"EXPSNAP\0\x03\x00\x10\x00").expect("corrupt");
    let restarted = store(10);
    let restored = restarted.restore_snapshot(&path, &catalog, OnInvalid::Refuse).expect("restore");
    assert_eq!(restored.loaded.as_ref().map(|(p, l)| (p.clone(), l.restored)), Some((dir.path().join("x.tmp.prev"), 1)));
    assert_eq!(restored.set_aside.len(), 1);
    assert!(!path.exists() && restored.set_aside[0].to.exists());
    assert_eq!(restarted.len(), 1);

    // Both corrupt: refused, naming both files; or moved aside and started empty.
    std::fs::write(&path, b"nonsense").expect("corrupt");
    std::fs::write(dir.path().join("x.tmp.prev"), b"nonsense").expect("corrupt");
    let refused = store(10).restore_snapshot(&path, &catalog, OnInvalid::Refuse).expect_err("refused").to_string();
    assert!(refused.contains("x.tmp is not") && refused.contains("x.tmp.prev is not"), "{refused}");
    let empty = store(10);
    let restored = empty.restore_snapshot(&path, &catalog, OnInvalid::StartEmpty).expect("start empty");
    assert!(restored.loaded.is_none() && restored.set_aside.len() == 2 && empty.is_empty());
    assert!(!path.exists() && !dir.path().join("x.tmp.prev").exists());
    // Set aside in the same second as the first, no file set aside overwrites another.
    let aside = std::fs::read_dir(dir.path())
        .expect("dir")
        .filter(|e| e.as_ref().is_ok_and(|e| e.file_name().to_string_lossy().contains(".corrupt-")))
        .count();
    assert_eq!(aside, 3);
    // Nothing on disk is a first start.
    assert!(store(10).restore_snapshot(&path, &catalog, OnInvalid::Refuse).expect("first start").loaded.is_none());
}

fn store_from(path: &std::path::Path, catalog: &Catalog) -> Store {
    let s = store(10);
    s.load_snapshot(path, catalog).expect("load");
    s
}

#[test]
fn a_snapshot_needs_a_folder_that_exists_and_a_file_name() {
    let dir = tempfile::tempdir().expect("temp dir");
    let missing = dir.path().join("no-such-folder").join("state.snap");
    assert!(store(10).save_snapshot(&missing).is_err());
    let message = check_writable(&missing).expect_err("no folder").to_string();
    assert!(message.contains("no-such-folder"), "{message}");
    assert!(matches!(store(10).save_snapshot(std::path::Path::new("/")), Err(SnapshotError::NotAFile { .. })));
    assert!(check_writable(&dir.path().join("state.snap")).is_ok());
    assert_eq!(std::fs::read_dir(dir.path()).expect("dir").count(), 0, "the check leaves nothing behind");
}

#[test]
fn frames_of_one_stream_posted_from_many_threads_are_all_stepped_once_in_some_order() {
    let catalog = catalog();
    let cross = catalog.get("cross").expect("cross").clone();
    let store = Store::new(StoreConfig { max_pending: 1000, ..*store(10).config() });
    let s = id("s");
    std::thread::scope(|scope| {
        for t in 0..4 {
            let (store, cross, s) = (&store, &cross, &s);
            scope.spawn(move || {
                for i in 0..50 {
                    store.submit(s, cross, None, &frame(t * 50 + i)).expect("frame");
                }
            });
        }
    });
    assert_eq!(store.summary(&s).map(|x| (x.frames_seen, x.last_seq)), Some((200, 199)));
}

/// A snapshot written before the roles became types (`tests/fixtures/streams-v3.snap`, commit
/// 1638674: one stream per built-in model, four frames each) restores every stream to the state
/// it was saved in: its last frame, stepped again from the restored state, gives the fault score
/// it gave then, and the tracks are the saved ones.
#[test]
fn a_snapshot_from_before_the_role_types_restores_every_stream_as_it_was() {
    use crate::filter::{PairState, SaliencyState, Track};
    let catalog = catalog();
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/streams-v3.snap");
    let store = store(10);
    assert_eq!(store.load_snapshot(&path, &catalog).expect("load"), SnapshotLoad { restored: 5, dropped: 0 });
    // The fault scores of the saved streams' last frames, as the file holds them.
    for (name, score) in
        [("s-lane", 0.99655175), ("s-wafer", 0.99999833), ("s-cross", 1.0), ("s-hands", 0.79555553), ("s-hand", 0.64)]
    {
        let last = store.last_frame(&id(name)).expect("restored");
        assert_eq!(last.result.fault_score, score, "{name}");
        assert_eq!(store.summary(&id(name)).map(|s| (s.last_seq, s.frames_seen, s.last_fault_score)), Some((4, 4, score)));
        // A fresh stream's first frame has none: this one comes from the restored basis or track.
        assert!(last.result.expectation.is_some(), "{name}: an expectation from the restored state");
    }
    let right = Track { x: 18.070997, y: 26.217852, radius: 9.0 };
    let saved = [
        ("s-hand", RoleState::Saliency(SaliencyState { track: Some(right) })),
        (
            "s-hands",
            RoleState::Pair(PairState {
                first: Some(right),
                partner: Some(Track { x: 31.667814, y: 21.77791, radius: 9.0 }),
                candidates: [None, None],
                crossed: 21,
            }),
        ),
    ];
    for (name, state) in saved {
        let last = store.last_frame(&id(name)).expect("restored");
        assert_eq!(filter::step(&last.model.model, &state, &last.frame).expect("steps").result, last.result, "{name}");
    }
}

#[test]
fn a_restart_replaces_a_stream_only_once_its_frame_has_stepped() {
    let catalog = catalog();
    let cross = catalog.get("cross").expect("cross");
    let store = store(10);
    let s = id("s");
    for i in 0..3 {
        store.submit(&s, cross, Some(10 + i), &frame(i as usize)).expect("frame");
    }
    let before = store.summary(&s);
    assert!(store.restart(&s, cross, None, &frame(0)[..99]).is_err(), "a short frame");
    assert_eq!(store.summary(&s), before, "a refused restart leaves the stream");
    let restarted = store.restart(&s, cross, None, &frame(5)).expect("restart");
    let fresh = filter::step(&cross.model, &RoleState::new(&cross.model), &frame(5)).expect("step");
    assert_eq!((restarted.seq, restarted.created, &restarted.result), (0, true, &fresh.result));
    assert_eq!(store.summary(&s).map(|x| (x.last_seq, x.frames_seen)), Some((0, 1)));
    // Stepped alone, the same frame gives the same result and keeps nothing.
    let alone = step_alone(cross, Some(4), &frame(5)).expect("alone");
    assert_eq!((alone.seq, &alone.result), (4, &fresh.result));
    assert_eq!(store.len(), 1);
}

/// An unlabelled trace model's streams carry a tracked score: through a snapshot file and through
/// a record body (what Redis holds) they go on exactly as a stream that never stopped, and a
/// version-3 record body (no tracked score) still decodes.
#[test]
fn a_tracked_score_survives_snapshots_and_records() {
    use crate::modelfile::{ModelFile, ModelKind};
    let rows = ndarray::Array2::from_shape_fn((300, 4), |(i, j)| ((i * 7 + j * 3) % 11) as f32 / 11.0 + (i as f32 * 0.1).sin());
    let budget = crate::tasks::wafer::train::Budget { max_epochs: 20, ..crate::tasks::wafer::train::Budget::new(1) };
    let model = crate::tasks::wafer::train::unsupervised_model("tracked", rows.view(), &budget).expect("model");
    let catalog = Catalog::new(vec![ModelFile { kind: ModelKind::Trace, model }]).expect("catalog");
    let served = catalog.get("tracked").expect("served");
    let row = |i: usize| rows.row(i % 300).to_vec();
    let (first, uninterrupted) = (store(10), store(10));
    for i in 0..40 {
        for s in [&first, &uninterrupted] {
            s.submit(&id("t"), served, None, &row(i)).expect("frame");
        }
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("state.snap");
    first.save_snapshot(&path).expect("save");
    let restarted = store(10);
    assert_eq!(restarted.load_snapshot(&path, &catalog).expect("load"), SnapshotLoad { restored: 1, dropped: 0 });
    let records = first.records().expect("records");
    let (_, stream) = super::snapshot::decode_record(&records[0].2, &catalog).expect("record decodes");
    let RoleState::Emphasize(state) = &stream.prev else { panic!("an emphasise stream") };
    assert!(state.tracked.is_some(), "the record holds the tracked score");
    // A spike, then normal rows: the score depends on the tracked state at every one of them.
    for i in 40..50 {
        let mut frame = row(i);
        if i == 41 {
            frame[0] += 5.0;
        }
        let want = uninterrupted.submit(&id("t"), served, None, &frame).expect("frame");
        assert_eq!(restarted.submit(&id("t"), served, None, &frame).expect("frame").result, want.result, "frame {i}");
    }
    // The same stream's body cut before the tracked score is a version-3 record: it decodes,
    // with the stream's score starting afresh.
    let body = &records[0].2;
    let v3_len = body.len() - 1 - 3 * 4;
    let (_, older) = super::snapshot::decode_record(&body[..v3_len], &catalog).expect("a version-3 body decodes");
    assert!(matches!(&older.prev, RoleState::Emphasize(s) if s.tracked.is_none() && s.fed.is_some()));
}
