//! All stream state in one file, so a restarted server continues every stream.
//!
//! Layout: the magic `EXPSNAP\0`, a format version (u16 LE), then one record per stream — its
//! length (u32 LE), CRC-32 (u32 LE) and a postcard body — and a zero length to end, the last
//! bytes of the file. A reader checks every length against the bytes left before it allocates.
//!
//! Generations: the newest snapshot is at the target path and the one before it beside it as
//! `NAME.prev`. A snapshot is written to `NAME.tmp` (the name with a suffix, so it can never be
//! the target), synced, the newest renamed to `.prev`, the new one renamed to the target and the
//! folder synced, so that a power cut leaves either generation whole. A write that fails
//! removes its temp file. On start the newest valid generation is loaded.

use std::borrow::Cow;
use std::ffi::OsString;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicUsize;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use super::{lock, Catalog, Entry, Slot, SlotState, Store, Stream, StreamId, StreamSummary};
use crate::filter::{Candidate, EmphasizeState, LearnedState, PairState, Role, RoleState, SaliencyState, Track, Tracked};

const MAGIC: &[u8; 8] = b"EXPSNAP\0";
/// 2: a stream keeps its expectation's basis (hidden units or fed frame), not the expectation.
/// 3: and a pair model's second track with its counters (version 2 files still load).
/// 4: and an emphasise stream's tracked score (versions 2 and 3 still load).
const VERSION: u16 = 4;
const OLDEST_VERSION: u16 = 2;

#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    #[error("snapshot {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("snapshot {path} is not an expectd snapshot of version {OLDEST_VERSION} to {VERSION}")]
    Format { path: String },
    #[error("snapshot {path} is corrupt: {what}")]
    Corrupt { path: String, what: String },
    #[error("snapshot path {path} does not name a file")]
    NotAFile { path: String },
    /// Every generation on disk failed to load (each error names its file).
    #[error("no snapshot generation is valid: {}", .0.iter().map(ToString::to_string).collect::<Vec<_>>().join("; "))]
    NoValidGeneration(Vec<SnapshotError>),
}

/// What loading a snapshot did.
#[derive(Debug, Default, PartialEq, Eq)]
pub struct SnapshotLoad {
    pub restored: usize,
    /// Streams whose model is gone or was replaced by a different version, or over capacity.
    pub dropped: usize,
}

/// What to do on start when no generation of the snapshot is valid.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OnInvalid {
    /// Refuse to start ([`SnapshotError::NoValidGeneration`]).
    Refuse,
    /// Move every invalid generation aside and start with no streams.
    StartEmpty,
}

/// What starting from the generations on disk did.
#[derive(Debug, Default)]
pub struct Restored {
    /// The generation loaded and what it held; `None` when none was loaded.
    pub loaded: Option<(PathBuf, SnapshotLoad)>,
    /// Invalid generations, moved aside so that the next write does not rotate them over a good one.
    pub set_aside: Vec<SetAside>,
}

#[derive(Debug)]
pub struct SetAside {
    pub to: PathBuf,
    pub error: SnapshotError,
}

/// `path` with `suffix` appended to its file name.
fn beside(path: &Path, suffix: &str) -> Result<PathBuf, SnapshotError> {
    let name = path.file_name().ok_or_else(|| SnapshotError::NotAFile { path: path.display().to_string() })?;
    let mut name = OsString::from(name);
    name.push(suffix);
    Ok(path.with_file_name(name))
}

/// The generation before the newest.
fn previous(path: &Path) -> Result<PathBuf, SnapshotError> {
    beside(path, ".prev")
}

/// The folder holding `path` ("." for a bare file name).
fn folder(path: &Path) -> &Path {
    path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."))
}

/// Removes the temp file unless the write got as far as renaming it.
struct TempFile<'a>(Option<&'a Path>);

impl Drop for TempFile<'_> {
    fn drop(&mut self) {
        if let Some(path) = self.0 {
            let _ = std::fs::remove_file(path);
        }
    }
}

/// Checks that snapshots can be written to `path` (its folder exists and takes a file), by
/// making and removing the temp file: a typo in the path is refused on start, not found at
/// shutdown.
pub fn check_writable(path: &Path) -> Result<(), SnapshotError> {
    let tmp = beside(path, ".tmp")?;
    let io = |source| SnapshotError::Io { path: path.display().to_string(), source };
    File::create(&tmp).map_err(io)?;
    std::fs::remove_file(&tmp).map_err(io)
}

#[derive(Serialize, Deserialize)]
struct StreamV2<'a> {
    id: Cow<'a, str>,
    model: Cow<'a, str>,
    model_version: Cow<'a, str>,
    last_seq: u64,
    frames_seen: u64,
    last_seen_unix_ms: u64,
    last_fault_score: f32,
    gap: bool,
    prev_basis: Option<Cow<'a, [f32]>>,
    prev_track: Option<TrackV2>,
    last_frame: Cow<'a, [f32]>,
}

/// Version 3: a version-2 record followed by the pair state (postcard writes a struct's fields
/// one after another, so the first part is a version-2 record byte for byte).
#[derive(Serialize, Deserialize)]
struct StreamV3<'a> {
    #[serde(borrow)]
    base: StreamV2<'a>,
    prev_pair: Option<PairV3>,
}

/// Version 4: a version-3 record followed by an emphasise stream's tracked score (short mean,
/// mean, spread), so the first part is a version-3 record byte for byte.
#[derive(Serialize, Deserialize)]
struct StreamV4<'a> {
    #[serde(borrow)]
    base: StreamV3<'a>,
    tracked: Option<(f32, f32, f32)>,
}

/// A record body of format `version` (a record of Redis, which holds no version, is tried as
/// the current one first, then as version 3: a version-3 body ends where a version-4 one goes
/// on, so it does not decode as one).
fn decode_body(version: Option<u16>, body: &[u8]) -> Result<StreamV4<'_>, postcard::Error> {
    let v3 = |body| postcard::from_bytes(body).map(|base| StreamV4 { base, tracked: None });
    match version {
        Some(2) => postcard::from_bytes(body).map(|base| StreamV4 { base: StreamV3 { base, prev_pair: None }, tracked: None }),
        Some(3) => v3(body),
        Some(_) => postcard::from_bytes(body),
        None => postcard::from_bytes(body).or_else(|_| v3(body)),
    }
}

type TrackV2 = (f32, f32, f32);

#[derive(Default, Serialize, Deserialize)]
struct PairV3 {
    partner: Option<TrackV2>,
    candidates: [Option<(f32, f32, u32)>; 2],
    crossed: u32,
}

impl PairV3 {
    fn of(p: &PairState) -> Self {
        PairV3 {
            partner: p.partner.map(track_of),
            candidates: p.candidates.map(|c| c.map(|c| (c.x, c.y, c.frames))),
            crossed: p.crossed,
        }
    }
}

fn track_of(t: Track) -> TrackV2 {
    (t.x, t.y, t.radius)
}

fn track_from((x, y, radius): TrackV2) -> Track {
    Track { x, y, radius }
}

/// A state's record fields: the basis (a learned role's hidden units or an emphasise stream's
/// fed frame), the (first) track, a pair's second track with its counters, and an emphasise
/// stream's tracked score.
struct Fields<'a> {
    basis: Option<&'a [f32]>,
    track: Option<TrackV2>,
    pair: Option<PairV3>,
    tracked: Option<TrackedV4>,
}

fn fields_of(state: &RoleState) -> Fields<'_> {
    let none = Fields { basis: None, track: None, pair: None, tracked: None };
    match state {
        RoleState::Deemphasize(s) | RoleState::Observe(s) => Fields { basis: s.basis.as_deref(), ..none },
        RoleState::Emphasize(s) => {
            Fields { basis: s.fed.as_deref(), tracked: s.tracked.map(|t| (t.short, t.mean, t.spread)), ..none }
        }
        RoleState::Saliency(s) => Fields { track: s.track.map(track_of), ..none },
        RoleState::Pair(s) => Fields { track: s.first.map(track_of), pair: Some(PairV3::of(s)), ..none },
    }
}

type TrackedV4 = (f32, f32, f32);

/// The state of `role` that a record's fields hold; `None` when it holds a field the role does
/// not keep.
fn state_from(
    role: &Role,
    basis: Option<Box<[f32]>>,
    track: Option<TrackV2>,
    pair: Option<PairV3>,
    tracked: Option<TrackedV4>,
) -> Option<RoleState> {
    let learned = |basis| (track.is_none() && pair.is_none()).then_some(LearnedState { basis });
    if tracked.is_some() && !matches!(role, Role::Emphasize(_)) {
        return None;
    }
    Some(match role {
        Role::Deemphasize(_) => RoleState::Deemphasize(learned(basis)?),
        Role::Observe(_) => RoleState::Observe(learned(basis)?),
        Role::Emphasize(_) => RoleState::Emphasize(EmphasizeState {
            fed: learned(basis)?.basis,
            tracked: tracked.map(|(short, mean, spread)| Tracked { short, mean, spread }),
        }),
        Role::Saliency(_) if basis.is_none() && pair.is_none() => {
            RoleState::Saliency(SaliencyState { track: track.map(track_from) })
        }
        Role::Pair(_) if basis.is_none() => {
            let pair = pair.unwrap_or_default();
            RoleState::Pair(PairState {
                first: track.map(track_from),
                partner: pair.partner.map(track_from),
                candidates: pair.candidates.map(|c| c.map(|(x, y, frames)| Candidate { x, y, frames })),
                crossed: pair.crossed,
            })
        }
        Role::Saliency(_) | Role::Pair(_) => return None,
    })
}

impl<'a> StreamV4<'a> {
    fn of(id: &'a StreamId, s: &'a Stream) -> Self {
        let Fields { basis, track, pair, tracked } = fields_of(&s.prev);
        let base = StreamV2 {
            id: Cow::Borrowed(id.as_str()),
            model: Cow::Borrowed(s.model.model.name()),
            model_version: Cow::Borrowed(&s.model.version),
            last_seq: s.last_seq,
            frames_seen: s.frames_seen,
            last_seen_unix_ms: s.last_seen.duration_since(UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64),
            last_fault_score: s.last_fault_score,
            gap: s.gap,
            prev_basis: basis.map(Cow::Borrowed),
            prev_track: track,
            last_frame: Cow::Borrowed(&s.last_frame),
        };
        StreamV4 { base: StreamV3 { base, prev_pair: pair }, tracked }
    }
}

/// Why one stream's record (a snapshot's, or the shared state's) was not made a stream.
#[derive(Debug)]
pub(super) enum RecordError {
    Corrupt(String),
    /// The record's model, or the version it was stepped with, is not the one served here.
    Model {
        model: String,
        held: Option<String>,
        bound: String,
    },
}

/// One stream as a snapshot's record body: the Redis backend keeps these same bytes.
pub(super) fn encode_record(id: &StreamId, stream: &Stream) -> Result<Vec<u8>, postcard::Error> {
    postcard::to_allocvec(&StreamV4::of(id, stream))
}

/// A record body (of the current version) made a stream again, checked as a snapshot's is.
pub(super) fn decode_record(body: &[u8], catalog: &Catalog) -> Result<(StreamId, Stream), RecordError> {
    let record = decode_body(None, body).map_err(|e| RecordError::Corrupt(e.to_string()))?;
    let base = &record.base.base;
    let served = catalog.get(&base.model);
    if served.is_none_or(|m| m.version != base.model_version) {
        return Err(RecordError::Model {
            model: base.model.to_string(),
            held: served.map(|m| m.version.clone()),
            bound: base.model_version.to_string(),
        });
    }
    restore(record, catalog).ok_or_else(|| RecordError::Corrupt("the record does not fit its model".into()))
}

/// What a record says about its stream, without its model (a listing names streams of every model).
pub(super) fn record_summary(body: &[u8]) -> Option<StreamSummary> {
    let record: StreamV3 = postcard::from_bytes(body).ok()?;
    let r = record.base;
    Some(StreamSummary {
        id: StreamId::parse(&r.id).ok()?,
        model: r.model.into_owned(),
        last_seq: r.last_seq,
        frames_seen: r.frames_seen,
        last_seen: UNIX_EPOCH + Duration::from_millis(r.last_seen_unix_ms),
        last_fault_score: r.last_fault_score,
    })
}

impl Store {
    /// Every stream's record and last seq, in no order (to move them to another backend).
    pub(super) fn records(&self) -> Result<Vec<(StreamId, u64, Vec<u8>)>, postcard::Error> {
        let mut out = Vec::new();
        for shard in self.shared.shards.iter() {
            let slots: Vec<_> = lock(shard).map.iter().map(|(id, e)| (id.clone(), e.slot.clone())).collect();
            for (id, slot) in slots {
                if let SlotState::Live(stream) = &*lock(&slot.state) {
                    let body = encode_record(&id, stream)?;
                    out.push((id, stream.last_seq, body));
                }
            }
        }
        Ok(out)
    }

    /// Writes every stream to `path`, the newest generation (see the module notes); returns how many.
    pub fn save_snapshot(&self, path: &Path) -> Result<usize, SnapshotError> {
        let _saving = lock(&self.shared.saving);
        let tmp = beside(path, ".tmp")?;
        let previous = previous(path)?;
        let at = |p: &Path| {
            let p = p.display().to_string();
            move |source| SnapshotError::Io { path: p, source }
        };
        let mut guard = TempFile(Some(&tmp));
        let file = File::create(&tmp).map_err(at(&tmp))?;
        let (file, written) = self.write_streams(BufWriter::new(file)).map_err(|e| match e {
            Written::Io(source) => SnapshotError::Io { path: tmp.display().to_string(), source },
            Written::Encode(what) => SnapshotError::Corrupt { path: tmp.display().to_string(), what },
        })?;
        file.sync_all().map_err(at(&tmp))?;
        drop(file);
        match std::fs::rename(path, &previous) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(at(path)(e)),
            _ => {}
        }
        std::fs::rename(&tmp, path).map_err(at(path))?;
        guard.0 = None;
        // The renames are entries of the folder: synced, they survive a power cut.
        let dir = folder(path);
        File::open(dir).and_then(|d| d.sync_all()).map_err(at(dir))?;
        Ok(written)
    }

    fn write_streams(&self, mut out: BufWriter<File>) -> Result<(File, usize), Written> {
        out.write_all(MAGIC)?;
        out.write_all(&VERSION.to_le_bytes())?;
        let mut written = 0;
        let mut body = Vec::new();
        for shard in self.shared.shards.iter() {
            let slots: Vec<_> = lock(shard).map.iter().map(|(id, e)| (id.clone(), e.slot.clone())).collect();
            for (id, slot) in slots {
                body.clear();
                {
                    let state = lock(&slot.state);
                    let SlotState::Live(stream) = &*state else { continue };
                    let record = StreamV4::of(&id, stream);
                    body = postcard::to_extend(&record, std::mem::take(&mut body)).map_err(|e| Written::Encode(e.to_string()))?;
                }
                out.write_all(&(body.len() as u32).to_le_bytes())?;
                out.write_all(&crc32fast::hash(&body).to_le_bytes())?;
                out.write_all(&body)?;
                written += 1;
            }
        }
        out.write_all(&0u32.to_le_bytes())?;
        Ok((out.into_inner().map_err(|e| e.into_error())?, written))
    }

    /// Starts from the newest valid generation of the snapshot at `path`: the newest, else the
    /// one before it (the newest is then moved aside as `NAME.corrupt-UNIXTIME`). With neither
    /// on disk the store stays empty. When every generation on disk is invalid, `on_invalid`
    /// decides: refuse, or move them aside and start empty.
    pub fn restore_snapshot(&self, path: &Path, catalog: &Catalog, on_invalid: OnInvalid) -> Result<Restored, SnapshotError> {
        let mut restored = Restored::default();
        let mut invalid = Vec::new();
        for generation in [path.to_path_buf(), previous(path)?] {
            if !generation.exists() {
                continue;
            }
            match self.load_snapshot(&generation, catalog) {
                Ok(load) => {
                    restored.loaded = Some((generation, load));
                    break;
                }
                Err(error) => invalid.push((generation, error)),
            }
        }
        if restored.loaded.is_none() && !invalid.is_empty() && on_invalid == OnInvalid::Refuse {
            return Err(SnapshotError::NoValidGeneration(invalid.into_iter().map(|(_, e)| e).collect()));
        }
        let stamp = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
        for (file, error) in invalid {
            // A file set aside earlier in the same second keeps its name: this one takes the next.
            let mut to = beside(&file, &format!(".corrupt-{stamp}"))?;
            for n in 1.. {
                if !to.exists() {
                    break;
                }
                to = beside(&file, &format!(".corrupt-{stamp}.{n}"))?;
            }
            std::fs::rename(&file, &to).map_err(|source| SnapshotError::Io { path: file.display().to_string(), source })?;
            restored.set_aside.push(SetAside { to, error });
        }
        Ok(restored)
    }

    /// Restores the streams in the snapshot file `path` whose model `catalog` still serves at
    /// the same version; nothing when the file is invalid. The store should be empty; streams
    /// are restored in their last-seen order, so the least recently used stream is still the
    /// first evicted, and only the most recent `max_streams` are kept.
    pub fn load_snapshot(&self, path: &Path, catalog: &Catalog) -> Result<SnapshotLoad, SnapshotError> {
        let p = || path.display().to_string();
        let io = |source| SnapshotError::Io { path: p(), source };
        let file = File::open(path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        let (streams, dropped) = read_streams(BufReader::new(file), len, catalog).map_err(|e| match e {
            Undecoded::Io(source) => SnapshotError::Io { path: p(), source },
            Undecoded::Format => SnapshotError::Format { path: p() },
            Undecoded::Corrupt(what) => SnapshotError::Corrupt { path: p(), what },
        })?;
        Ok(self.insert_restored(streams, dropped))
    }

    pub(super) fn insert_restored(&self, mut streams: Vec<(StreamId, Stream)>, dropped: usize) -> SnapshotLoad {
        let mut load = SnapshotLoad { restored: 0, dropped };
        streams.sort_by_key(|(_, s)| s.last_seen);
        let skip = streams.len().saturating_sub(self.shared.config.max_streams);
        load.dropped += skip;
        let seen_ms = self.now_ms();
        for (id, stream) in streams.into_iter().skip(skip) {
            let tick = self.shared.clock.fetch_add(1, Ordering::Relaxed);
            let slot = Arc::new(Slot { pending: AtomicUsize::new(0), state: Mutex::new(SlotState::Live(Box::new(stream))) });
            let mut shard = lock(self.shard(&id));
            match shard.map.insert(id.clone(), Entry { slot, tick, seen_ms }) {
                Some(old) => {
                    shard.order.remove(&old.tick);
                }
                None => {
                    self.shared.len.fetch_add(1, Ordering::Relaxed);
                }
            }
            shard.order.insert(tick, id);
            load.restored += 1;
        }
        load
    }
}

enum Written {
    Io(std::io::Error),
    Encode(String),
}

impl From<std::io::Error> for Written {
    fn from(e: std::io::Error) -> Self {
        Written::Io(e)
    }
}

/// Why a snapshot's bytes did not decode (the caller names the file).
enum Undecoded {
    Io(std::io::Error),
    Format,
    Corrupt(String),
}

/// The streams of a snapshot of `len` bytes whose models `catalog` serves, and how many records
/// were dropped. Every length is checked against the bytes left before anything is allocated,
/// and nothing may follow the end marker.
fn read_streams(mut input: impl Read, len: u64, catalog: &Catalog) -> Result<(Vec<(StreamId, Stream)>, usize), Undecoded> {
    let mut head = [0u8; 10];
    input.read_exact(&mut head).map_err(|_| Undecoded::Format)?;
    let version = u16::from_le_bytes([head[8], head[9]]);
    if &head[..8] != MAGIC || !(OLDEST_VERSION..=VERSION).contains(&version) {
        return Err(Undecoded::Format);
    }
    let mut left = len.saturating_sub(head.len() as u64);
    let corrupt = |what: String| Undecoded::Corrupt(what);
    let truncated = |e: std::io::Error| match e.kind() {
        std::io::ErrorKind::UnexpectedEof => Undecoded::Corrupt("truncated".into()),
        _ => Undecoded::Io(e),
    };
    let (mut streams, mut dropped) = (Vec::new(), 0);
    let mut body = Vec::new();
    for record in 0.. {
        let mut word = [0u8; 4];
        if left < 4 {
            return Err(corrupt(format!("truncated before record {record}'s length")));
        }
        input.read_exact(&mut word).map_err(truncated)?;
        left -= 4;
        let size = u32::from_le_bytes(word);
        if size == 0 {
            break;
        }
        if u64::from(size) + 4 > left {
            return Err(corrupt(format!("record {record} says {size} bytes, but only {} are left", left.saturating_sub(4))));
        }
        input.read_exact(&mut word).map_err(truncated)?;
        body.resize(size as usize, 0);
        input.read_exact(&mut body).map_err(truncated)?;
        left -= u64::from(size) + 4;
        if crc32fast::hash(&body) != u32::from_le_bytes(word) {
            return Err(corrupt(format!("record {record}: checksum mismatch")));
        }
        let decoded = decode_body(Some(version), &body);
        match restore(decoded.map_err(|e| corrupt(format!("record {record}: {e}")))?, catalog) {
            Some(stream) => streams.push(stream),
            None => dropped += 1,
        }
    }
    // The file may have grown since its length was read: the end marker must end it.
    if left > 0 || input.read(&mut [0u8; 1]).map_err(Undecoded::Io)? > 0 {
        return Err(corrupt(format!("{} bytes after the end marker", left.max(1))));
    }
    Ok((streams, dropped))
}

/// A stream from its record, if its model is still served at the same version and the record
/// fits the model (its role's own checks, [`RoleState::check`]).
fn restore(record: StreamV4, catalog: &Catalog) -> Option<(StreamId, Stream)> {
    let StreamV4 { base: StreamV3 { base: record, prev_pair }, tracked } = record;
    let id = StreamId::parse(&record.id).ok()?;
    let model = catalog.get(&record.model).filter(|m| m.version == record.model_version)?.clone();
    let basis = record.prev_basis.map(|e| e.into_owned().into_boxed_slice());
    let prev = state_from(model.model.role(), basis, record.prev_track, prev_pair, tracked)?;
    prev.check(&model.model).ok()?;
    if record.last_frame.len() != model.model.shape().len() || !record.last_frame.iter().all(|x| x.is_finite()) {
        return None;
    }
    let stream = Stream {
        model,
        last_seq: record.last_seq,
        frames_seen: record.frames_seen,
        last_seen: UNIX_EPOCH + Duration::from_millis(record.last_seen_unix_ms),
        last_fault_score: record.last_fault_score,
        gap: record.gap,
        prev,
        last_frame: record.last_frame.into_owned().into_boxed_slice(),
        next: None,
    };
    Some((id, stream))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::builtin::builtin_models;

    fn record<'a>(
        catalog: &Catalog,
        model: &'a str,
        last_frame: &'a [f32],
        track: TrackV2,
        pair: Option<PairV3>,
    ) -> StreamV4<'a> {
        let version = catalog.get(model).map(|m| m.version.clone()).unwrap_or_default();
        let base = StreamV3 {
            base: StreamV2 {
                id: Cow::Borrowed("h"),
                model: Cow::Borrowed(model),
                model_version: Cow::Owned(version),
                last_seq: 1,
                frames_seen: 1,
                last_seen_unix_ms: 0,
                last_fault_score: 0.0,
                gap: false,
                prev_basis: None,
                prev_track: Some(track),
                last_frame: Cow::Borrowed(last_frame),
            },
            prev_pair: pair,
        };
        StreamV4 { base, tracked: None }
    }

    #[test]
    fn a_record_whose_track_is_not_finite_or_has_no_radius_is_dropped() {
        let catalog = Catalog::new(builtin_models().expect("built-in models")).expect("catalog");
        let frame = vec![0.0; 48 * 48];
        let pair =
            |partner, candidate_x| PairV3 { partner: Some(partner), candidates: [None, Some((candidate_x, 1.0, 1))], crossed: 0 };
        let ok = (20.0, 24.0, 9.0);
        assert!(restore(record(&catalog, "hand", &frame, ok, None), &catalog).is_some());
        assert!(restore(record(&catalog, "hands", &frame, ok, Some(pair(ok, 3.0))), &catalog).is_some());
        assert!(restore(record(&catalog, "hands", &frame, ok, None), &catalog).is_some(), "a pair record of version 2");
        assert!(restore(record(&catalog, "hand", &frame, ok, Some(pair(ok, 3.0))), &catalog).is_none(), "not a pair model");
        for bad in [(f32::NAN, 24.0, 9.0), (20.0, f32::INFINITY, 9.0), (20.0, 24.0, 0.0), (20.0, 24.0, -1.0)] {
            assert!(restore(record(&catalog, "hand", &frame, bad, None), &catalog).is_none(), "{bad:?}");
            assert!(restore(record(&catalog, "hands", &frame, bad, Some(pair(ok, 3.0))), &catalog).is_none(), "{bad:?}");
            assert!(restore(record(&catalog, "hands", &frame, ok, Some(pair(bad, 3.0))), &catalog).is_none(), "partner {bad:?}");
        }
        assert!(restore(record(&catalog, "hands", &frame, ok, Some(pair(ok, f32::NAN))), &catalog).is_none());
    }
}
