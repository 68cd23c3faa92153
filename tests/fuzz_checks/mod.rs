//! What each fuzz target checks of one input (`fuzz/` runs them under libFuzzer; the inputs
//! that once failed are replayed by `tests/fuzz_regressions.rs`). Each function panics when a
//! property fails; an input the code rightly refuses is not a failure.
#![allow(dead_code)]

use std::sync::{Arc, OnceLock};
use std::time::Duration;

use expectd::dataset::{decode_image, image_to_input, ImageLimits};
use expectd::filter::{self, InputRange, RoleOutput, RoleState, Shape, StepResult, TaskOutput, Track};
use expectd::server::codec::FrameRequest;
use expectd::stream::{Catalog, CatalogModel, Store, StoreConfig, StreamId};

fn catalog() -> &'static Catalog {
    static CATALOG: OnceLock<Catalog> = OnceLock::new();
    CATALOG.get_or_init(|| Catalog::new(expectd::builtin::builtin_models().expect("built-in models")).expect("catalog"))
}

fn models() -> Vec<Arc<CatalogModel>> {
    catalog().iter().cloned().collect()
}

fn store() -> Store {
    Store::new(StoreConfig {
        max_streams: 8,
        idle_ttl: Duration::from_secs(3600),
        compact_after: Duration::from_secs(3600),
        max_pending: 4,
    })
}

/// The fast JSON frame reader gives exactly what serde_json gives, or both refuse.
pub fn frame_json(data: &[u8]) {
    let fast = FrameRequest::from_json(data);
    let slow = serde_json::from_slice::<FrameRequest>(data);
    match (fast, slow) {
        (Ok(a), Ok(b)) => {
            assert_eq!((&a.model, a.seq), (&b.model, b.seq));
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
            assert_eq!(bits(&a.frame), bits(&b.frame));
        }
        (Err(_), Err(_)) => {}
        (a, b) => panic!("the frame reader and serde_json disagree: {a:?} against {b:?}"),
    }
}

/// Every value a step reports is a number, and the fault score is in [0, 1].
fn assert_finite_result(result: &StepResult) {
    let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
    assert!((0.0..=1.0).contains(&result.fault_score), "fault score {}", result.fault_score);
    match &result.output {
        TaskOutput::Class { probabilities, .. } | TaskOutput::Fault { probabilities, .. } => assert!(finite(probabilities)),
        TaskOutput::Position { values, fit_errors, units } => {
            assert!(finite(values) && finite(fit_errors) && finite(units), "{:?}", result.output)
        }
        TaskOutput::None => {}
    }
    for part in [&result.expectation, &result.difference, &result.filtered] {
        assert!(part.as_deref().is_none_or(finite));
    }
    assert!(result.statistic.is_none_or(f32::is_finite), "statistic {:?}", result.statistic);
    let tracks: Vec<&Track> = match &result.role {
        RoleOutput::Deemphasize | RoleOutput::Observe | RoleOutput::Emphasize => vec![],
        RoleOutput::Saliency { track } => track.iter().collect(),
        RoleOutput::Pair(pair) => pair.track.iter().chain(pair.partner.track.iter()).collect(),
    };
    for t in tracks {
        assert!(finite(&[t.x, t.y, t.radius]));
    }
}

/// A stream of little-endian f32 frames (the binary frame path): byte 0 picks the model, byte
/// 1 the number of frames, each frame's next byte its seq, and the rest is a pool of values the
/// frames are cut from in turn. A frame is accepted with a result that is all numbers, or
/// refused with the stream as it was.
pub fn frame_binary(data: &[u8]) {
    let [pick, count, rest @ ..] = data else { return };
    let models = models();
    let model = &models[usize::from(*pick) % models.len()];
    let (seqs, pool) = rest.split_at(rest.len().min(usize::from(*count % 8) + 1));
    let pool: Vec<f32> = pool.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    if pool.is_empty() {
        return;
    }
    let n = model.model.shape().len();
    let store = store();
    let id = StreamId::parse("fuzz").expect("name");
    for (i, seq) in seqs.iter().enumerate() {
        let frame: Vec<f32> = (0..n).map(|j| pool[(i * n + j) % pool.len()]).collect();
        let seq = seq.checked_sub(128).map(|s| u64::from(s) / 4);
        let before = store.summary(&id);
        match store.submit(&id, model, seq, &frame) {
            Ok(processed) => assert_finite_result(&processed.result),
            Err(_) => assert_eq!(store.summary(&id), before, "a refused frame changed the stream"),
        }
    }
}

/// A frame in the middle of `model`'s input range.
fn middle_frame(shape: Shape, range: InputRange) -> Vec<f32> {
    vec![(range.low + range.high) / 2.0; shape.len()]
}

/// A model file: byte 0 odd means "fix the header's body length and checksum" (so that the
/// body's decoding is reached), the rest is the file. A file that loads is a valid model that
/// steps a frame without panicking and saves to a file that loads as the same model.
pub fn model_file(data: &[u8]) {
    let [mode, file @ ..] = data else { return };
    let mut file = file.to_vec();
    if mode & 1 == 1 {
        fix_model_header(&mut file);
    }
    // A model that decodes was built by its validating constructor.
    let Ok(loaded) = expectd::modelfile::decode(&file) else { return };
    let model = &loaded.model;
    if let Ok(step) = filter::step(model, &RoleState::new(model), &middle_frame(model.shape(), model.range())) {
        assert_finite_result(&step.result);
    }
    // Compared as files: a model is not `Eq` (its floats).
    let saved = expectd::modelfile::encode(&loaded).expect("a loaded model saves");
    let again = expectd::modelfile::decode(&saved).expect("a saved model loads");
    assert_eq!(expectd::modelfile::encode(&again).expect("saves again"), saved);
}

/// Sets a model file's body length and CRC to those of the bytes after its header.
fn fix_model_header(file: &mut [u8]) {
    let Some(&kind_len) = file.get(10) else { return };
    let length_at = 11 + usize::from(kind_len) + 8;
    let body_at = length_at + 12;
    if file.len() < body_at {
        return;
    }
    let body_len = (file.len() - body_at) as u64;
    let crc = crc32fast::hash(&file[body_at..]);
    file[length_at..length_at + 8].copy_from_slice(&body_len.to_le_bytes());
    file[length_at + 8..body_at].copy_from_slice(&crc.to_le_bytes());
}

/// An image body: decoded within a small budget, it becomes a frame of values in the range.
pub fn image(data: &[u8]) {
    let Ok(img) = decode_image(data, "fuzz", ImageLimits { max_pixels: 1 << 20 }) else { return };
    let input = image_to_input(&img, Shape::new(10, 10).expect("shape"), InputRange::UNIT);
    assert!(input.iter().all(|v| (0.0..=1.0).contains(v)));
}

/// A snapshot file: byte 0 odd means "fix every record's checksum" (so that record decoding is
/// reached), the rest is the file. Whatever loads is exactly its records and the end marker, and
/// gives streams that each take a frame.
pub fn snapshot(data: &[u8]) {
    let [mode, file @ ..] = data else { return };
    let mut file = file.to_vec();
    if mode & 1 == 1 {
        fix_snapshot_checksums(&mut file);
    }
    let dir = std::env::temp_dir().join(format!("expectd-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("state.snap");
    std::fs::write(&path, &file).expect("write snapshot");
    let store = store();
    if store.load_snapshot(&path, catalog()).is_err() {
        assert!(store.is_empty(), "a refused snapshot left streams behind");
        return;
    }
    assert_eq!(records_end(&file), Some(file.len()), "a snapshot loaded with bytes after its end marker");
    for summary in store.list(None, None, usize::MAX) {
        let model = store.model_of(&summary.id).expect("a listed stream has a model");
        let frame = middle_frame(model.model.shape(), model.model.range());
        if let Ok(processed) = store.submit(&summary.id, &model, None, &frame) {
            assert_finite_result(&processed.result);
        }
    }
}

/// Each record of a snapshot's framing (after the 10-byte magic and version: a length, a CRC,
/// a body; a zero length ends it), as (where its CRC is, its body's range); then where the end
/// marker ends, if the records reach one.
fn records(file: &[u8]) -> (Vec<(usize, std::ops::Range<usize>)>, Option<usize>) {
    let mut found = Vec::new();
    let mut at = 10;
    while at + 4 <= file.len() {
        let len = u32::from_le_bytes([file[at], file[at + 1], file[at + 2], file[at + 3]]) as usize;
        if len == 0 {
            return (found, Some(at + 4));
        }
        let body = at + 8;
        if body + len > file.len() {
            break;
        }
        found.push((at + 4, body..body + len));
        at = body + len;
    }
    (found, None)
}

fn records_end(file: &[u8]) -> Option<usize> {
    records(file).1
}

/// Sets each record's CRC to its body's.
fn fix_snapshot_checksums(file: &mut [u8]) {
    for (crc_at, body) in records(file).0 {
        let crc = crc32fast::hash(&file[body]);
        file[crc_at..crc_at + 4].copy_from_slice(&crc.to_le_bytes());
    }
}
