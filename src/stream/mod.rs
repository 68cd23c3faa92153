//! Per-stream state: which model a stream is bound to, where its sequence is, and what the
//! filter carries from one frame to the next. Knows nothing of HTTP.
//!
//! Invariants:
//! - One stream is strictly serial (its own mutex, held only for the step itself); different
//!   streams never wait for each other except for a short map lookup in one of [`SHARDS`] shards.
//! - A rejected frame leaves the stream exactly as it was.
//! - Every value a stream holds or replies with is a finite number: a frame whose step is not
//!   all numbers is refused (`finite`).
//! - A stream keeps the state *before* its last frame and the last frame itself: the reply to a
//!   retried seq and the maps of `view.png` are that step run again (it is pure), and the state
//!   after the last frame is cached while the stream is active and dropped when it idles. A state
//!   holds the expectation's basis (for the lane model, the last two frames' 12 hidden units
//!   each), so an idle stream holds about one frame's worth of floats.
//! - Lock order: a shard, then a stream; never the reverse.

mod backend;
mod catalog;
mod finite;
pub mod redis;
mod seq;
mod snapshot;

pub use backend::{Page, StateLocation, Streams};
pub use catalog::{Catalog, CatalogModel};
pub use snapshot::{check_writable, OnInvalid, Restored, SetAside, SnapshotError, SnapshotLoad};

use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime};

use crate::filter::{self, FrameError, RoleState, StepResult};
use seq::Decision;

/// Number of independently locked parts of the stream map.
pub const SHARDS: usize = 64;
/// Longest stream name, in bytes.
pub const MAX_ID_LEN: usize = 128;

/// A checked stream name: 1 to [`MAX_ID_LEN`] characters from `[A-Za-z0-9._~-]`, but not `.`
/// or `..` (a client or proxy normalises those path segments away, so the name it sent is not
/// the one served). Shared, so the map and the recency order hold it without copying the text
/// on every frame.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct StreamId(Arc<str>);

impl StreamId {
    pub fn parse(name: &str) -> Result<Self, StreamError> {
        let ok = !name.is_empty()
            && name != "."
            && name != ".."
            && name.len() <= MAX_ID_LEN
            && name.bytes().all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-' | b'~'));
        if ok {
            Ok(StreamId(name.into()))
        } else {
            Err(StreamError::BadId { len: name.len() })
        }
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

#[derive(Clone, Copy, Debug)]
pub struct StoreConfig {
    pub max_streams: usize,
    /// A stream not seen for this long is forgotten.
    pub idle_ttl: Duration,
    /// A stream not seen for this long drops its cached next state (see the module invariants).
    pub compact_after: Duration,
    /// Frames of one stream allowed to wait for it at once; more are refused as [`StreamError::Busy`].
    pub max_pending: usize,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum StreamError {
    #[error("stream names are 1 to {MAX_ID_LEN} characters from A-Z a-z 0-9 . _ ~ -, not . or .. (got {len} bytes)")]
    BadId { len: usize },
    #[error("stream is bound to model {bound:?}; delete it to use {requested:?}")]
    ModelConflict { bound: String, requested: String },
    #[error("seq {seq} is older than the stream's last seq {last}")]
    StaleSeq { seq: u64, last: u64 },
    #[error("seq {seq} is the stream's last seq, sent with another frame; send the next seq, or the same frame to retry")]
    SeqReused { seq: u64 },
    #[error("this frame's {part} is not a finite number, so it is refused; {model} expects values in [{low}, {high}]")]
    NotFiniteResult { part: &'static str, model: String, low: f32, high: f32 },
    #[error(transparent)]
    Frame(#[from] FrameError),
    #[error("too many frames are waiting for this stream")]
    Busy,
    /// The shared state holds this stream for a model of the same name with other weights.
    #[error("stream was stepped with another version of model {model:?} than this replica serves ({held} here, {bound} there); serve the same model file everywhere")]
    ModelMismatch { model: String, held: String, bound: String },
    #[error("name a model (\"model\" in the JSON body or ?model=) for a stream's first frame")]
    ModelRequired,
    #[error("the stream state is unavailable: {0}")]
    StateUnavailable(String),
    #[error("after must be the `next` of the previous page, got {0:?}")]
    BadCursor(String),
    /// Other replicas kept winning the race for this stream.
    #[error("too many replicas are writing this stream at once")]
    Contended,
}

/// The outcome of one frame.
#[derive(Debug)]
pub struct Processed {
    pub seq: u64,
    /// The seq skipped ahead, so the stale expectation was not used.
    pub gap: bool,
    /// The seq was the last one again: this is the earlier reply, and nothing stepped.
    pub replayed: bool,
    /// This frame started the stream.
    pub created: bool,
    pub result: StepResult,
}

#[derive(Clone, Debug, PartialEq)]
pub struct StreamSummary {
    pub id: StreamId,
    pub model: String,
    pub last_seq: u64,
    pub frames_seen: u64,
    pub last_seen: SystemTime,
    pub last_fault_score: f32,
}

/// The last frame's step, run again: its input, and what the filter made of it.
#[derive(Debug)]
pub struct LastFrame {
    pub model: Arc<CatalogModel>,
    pub frame: Box<[f32]>,
    pub result: StepResult,
}

/// Why the store forgot a stream by itself.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Eviction {
    /// Idle past the TTL.
    Idle,
    /// The least recently used, past `max_streams`.
    Capacity,
}

/// Called with each stream the store evicts, after it is gone (the server tells watchers).
type EvictHook = Box<dyn Fn(&StreamId, Eviction) + Send + Sync>;

/// Counts kept by the store for the server to report.
#[derive(Debug, Default)]
pub struct StoreCounters {
    pub evicted_idle: AtomicU64,
    pub evicted_capacity: AtomicU64,
}

/// A cheap-to-clone handle on the shared stream map.
#[derive(Clone)]
pub struct Store {
    shared: Arc<Shared>,
}

struct Shared {
    shards: Box<[Mutex<Shard>]>,
    config: StoreConfig,
    len: AtomicUsize,
    /// Recency order: every use of a stream takes the next tick.
    clock: AtomicU64,
    epoch: Instant,
    counters: StoreCounters,
    /// Held while a snapshot is written: a periodic one still running at shutdown would
    /// otherwise write the same temp file as the last.
    saving: Mutex<()>,
    on_evict: std::sync::OnceLock<EvictHook>,
}

#[derive(Default)]
struct Shard {
    map: HashMap<StreamId, Entry>,
    /// tick → stream, oldest first: the LRU order, and the idle order.
    order: BTreeMap<u64, StreamId>,
    /// Streams whose tick is below this have been compacted.
    compacted_below: u64,
}

struct Entry {
    slot: Arc<Slot>,
    tick: u64,
    /// Milliseconds since the store's epoch.
    seen_ms: u64,
}

struct Slot {
    pending: AtomicUsize,
    state: Mutex<SlotState>,
}

enum SlotState {
    Live(Box<Stream>),
    /// Removed from the map (deleted or evicted): a waiter must look the stream up again.
    Gone,
}

struct Stream {
    model: Arc<CatalogModel>,
    last_seq: u64,
    frames_seen: u64,
    last_seen: SystemTime,
    last_fault_score: f32,
    gap: bool,
    /// The state the last frame was stepped from.
    prev: RoleState,
    last_frame: Box<[f32]>,
    /// The state after the last frame; `None` once compacted (recomputed on the next frame).
    next: Option<RoleState>,
}

impl Stream {
    /// A new stream whose first frame, as `seq`, was stepped (from a fresh state) into `step`.
    fn started(model: &Arc<CatalogModel>, seq: Option<u64>, frame: &[f32], step: filter::Step) -> (Stream, Processed) {
        let seq = seq::first(seq);
        let stream = Stream {
            model: model.clone(),
            last_seq: seq,
            frames_seen: 1,
            last_seen: SystemTime::now(),
            last_fault_score: step.result.fault_score,
            gap: false,
            prev: RoleState::new(&model.model),
            last_frame: frame.into(),
            next: Some(step.state),
        };
        (stream, Processed { seq, gap: false, replayed: false, created: true, result: step.result })
    }

    /// The last frame's step again (it is pure, and this frame was accepted before).
    fn replay(&self) -> Result<filter::Step, FrameError> {
        filter::step(&self.model.model, &self.prev, &self.last_frame)
    }

    fn last_frame(&self) -> Option<LastFrame> {
        let step = self.replay().ok()?;
        Some(LastFrame { model: self.model.clone(), frame: self.last_frame.clone(), result: step.result })
    }

    fn recompute_next(&self) -> RoleState {
        self.replay().map_or_else(|_| RoleState::new(&self.model.model), |s| s.state)
    }

    /// One more frame: the seq rules decide, then the frame is replayed, refused or stepped.
    /// A refused or failed frame leaves the stream as it was.
    fn submit(&mut self, model: &CatalogModel, requested: Option<u64>, frame: &[f32]) -> Result<Processed, StreamError> {
        if self.model.model.name() != model.model.name() {
            let (bound, requested) = (self.model.model.name().to_string(), model.model.name().to_string());
            return Err(StreamError::ModelConflict { bound, requested });
        }
        let same_frame = || self.last_frame.iter().map(|v| v.to_bits()).eq(frame.iter().map(|v| v.to_bits()));
        match seq::decide(self.last_seq, requested, same_frame) {
            Decision::Replay => {
                Ok(Processed { seq: self.last_seq, gap: self.gap, replayed: true, created: false, result: self.replay()?.result })
            }
            Decision::Reused { seq } => Err(StreamError::SeqReused { seq }),
            Decision::Stale { seq } => Err(StreamError::StaleSeq { seq, last: self.last_seq }),
            Decision::Step { seq, gap } => self.step(model, seq, gap, frame),
        }
    }

    /// Steps the frame from the stream's next state, or from a fresh one after a gap.
    fn step(&mut self, model: &CatalogModel, seq: u64, gap: bool, frame: &[f32]) -> Result<Processed, StreamError> {
        let fresh = RoleState::new(&model.model);
        if !gap && self.next.is_none() {
            self.next = Some(self.recompute_next());
        }
        let from = if gap { &fresh } else { self.next.as_ref().unwrap_or(&fresh) };
        let step = checked_step(&model.model, from, frame)?;
        self.prev = if gap { fresh } else { self.next.take().unwrap_or_else(|| RoleState::new(&model.model)) };
        // Same model, so the same length (step checked it); reuse the allocation.
        match self.last_frame.len() == frame.len() {
            true => self.last_frame.copy_from_slice(frame),
            false => self.last_frame = frame.into(),
        }
        self.next = Some(step.state);
        self.gap = gap;
        self.last_seq = seq;
        self.frames_seen += 1;
        self.last_seen = SystemTime::now();
        self.last_fault_score = step.result.fault_score;
        Ok(Processed { seq, gap, replayed: false, created: false, result: step.result })
    }

    fn summary(&self, id: &StreamId) -> StreamSummary {
        StreamSummary {
            id: id.clone(),
            model: self.model.model.name().to_string(),
            last_seq: self.last_seq,
            frames_seen: self.frames_seen,
            last_seen: self.last_seen,
            last_fault_score: self.last_fault_score,
        }
    }
}

/// One frame stepped from a fresh state and kept nowhere (a request without a stream), with the
/// checks of a stream's first frame.
pub fn step_alone(model: &CatalogModel, seq: Option<u64>, frame: &[f32]) -> Result<Processed, StreamError> {
    let step = checked_step(&model.model, &RoleState::new(&model.model), frame)?;
    Ok(Processed { seq: seq::first(seq), gap: false, replayed: false, created: false, result: step.result })
}

/// `filter::step`, refusing a step that is not all numbers (see `finite`): a stream only ever
/// holds finite state, and a reply only finite values.
fn checked_step(model: &filter::Model, from: &RoleState, frame: &[f32]) -> Result<filter::Step, StreamError> {
    let step = filter::step(model, from, frame)?;
    match finite::non_finite_part(&step) {
        None => Ok(step),
        Some(part) => {
            let range = model.range();
            Err(StreamError::NotFiniteResult { part, model: model.name().to_string(), low: range.low, high: range.high })
        }
    }
}

/// A poisoned lock only means a panic happened elsewhere while it was held; the data behind
/// these locks is only ever replaced whole, after the step succeeded, so it is still consistent.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Decrements a stream's waiting count when the frame is done, however it ends.
struct Pending<'a>(&'a AtomicUsize);

impl Drop for Pending<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}

impl Store {
    pub fn new(config: StoreConfig) -> Self {
        Store {
            shared: Arc::new(Shared {
                shards: (0..SHARDS).map(|_| Mutex::new(Shard::default())).collect(),
                config,
                len: AtomicUsize::new(0),
                clock: AtomicU64::new(1),
                epoch: Instant::now(),
                counters: StoreCounters::default(),
                saving: Mutex::new(()),
                on_evict: std::sync::OnceLock::new(),
            }),
        }
    }

    /// Sets the one function told of each eviction (a second call is ignored).
    pub fn on_evict(&self, hook: impl Fn(&StreamId, Eviction) + Send + Sync + 'static) {
        let _ = self.shared.on_evict.set(Box::new(hook));
    }

    pub fn config(&self) -> &StoreConfig {
        &self.shared.config
    }

    pub fn counters(&self) -> &StoreCounters {
        &self.shared.counters
    }

    /// Streams held.
    pub fn len(&self) -> usize {
        self.shared.len.load(Ordering::Relaxed)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Locks every shard in turn: a wedged store hangs here (and a readiness probe times out).
    pub fn reachable(&self) -> bool {
        self.shared.shards.iter().for_each(|s| drop(lock(s)));
        true
    }

    fn shard(&self, id: &StreamId) -> &Mutex<Shard> {
        use std::hash::BuildHasher;
        // A fixed hasher: the shard of a name does not need to be secret, only spread.
        let hash = std::hash::BuildHasherDefault::<std::collections::hash_map::DefaultHasher>::default().hash_one(id);
        &self.shared.shards[(hash as usize) % SHARDS]
    }

    fn now_ms(&self) -> u64 {
        self.shared.epoch.elapsed().as_millis() as u64
    }

    /// The stream's slot, marked as just used.
    fn touch(&self, id: &StreamId) -> Option<Arc<Slot>> {
        let tick = self.shared.clock.fetch_add(1, Ordering::Relaxed);
        let seen_ms = self.now_ms();
        let mut shard = lock(self.shard(id));
        let shard = &mut *shard;
        let entry = shard.map.get_mut(id)?;
        shard.order.remove(&entry.tick);
        shard.order.insert(tick, id.clone());
        entry.tick = tick;
        entry.seen_ms = seen_ms;
        Some(entry.slot.clone())
    }

    /// Adds stream `id` with its first frame already stepped (taking `first`); `None`, and
    /// `first` left alone, if the stream exists by now.
    fn create(
        &self,
        id: &StreamId,
        model: &Arc<CatalogModel>,
        seq: Option<u64>,
        frame: &[f32],
        first: &mut Option<filter::Step>,
    ) -> Option<Processed> {
        let tick = self.shared.clock.fetch_add(1, Ordering::Relaxed);
        let seen_ms = self.now_ms();
        let mut shard = lock(self.shard(id));
        if shard.map.contains_key(id) {
            return None;
        }
        let (stream, processed) = Stream::started(model, seq, frame, first.take()?);
        let slot = Arc::new(Slot { pending: AtomicUsize::new(0), state: Mutex::new(SlotState::Live(Box::new(stream))) });
        shard.map.insert(id.clone(), Entry { slot, tick, seen_ms });
        shard.order.insert(tick, id.clone());
        self.shared.len.fetch_add(1, Ordering::Relaxed);
        Some(processed)
    }

    /// Runs one frame of stream `id` through `model`.
    pub fn submit(
        &self,
        id: &StreamId,
        model: &Arc<CatalogModel>,
        seq: Option<u64>,
        frame: &[f32],
    ) -> Result<Processed, StreamError> {
        self.submit_from(id, model, seq, frame, None)
    }

    /// Starts stream `id` again with this frame, stepped from a fresh state: the stream, if
    /// there is one, is replaced only once the frame has been stepped (a refused frame leaves
    /// it as it was). A frame of the stream that arrives meanwhile follows the new start.
    pub fn restart(
        &self,
        id: &StreamId,
        model: &Arc<CatalogModel>,
        seq: Option<u64>,
        frame: &[f32],
    ) -> Result<Processed, StreamError> {
        let first = checked_step(&model.model, &RoleState::new(&model.model), frame)?;
        self.delete(id);
        self.submit_from(id, model, seq, frame, Some(first))
    }

    /// `submit`, with the first step of a new stream already made (`first`) or not.
    fn submit_from(
        &self,
        id: &StreamId,
        model: &Arc<CatalogModel>,
        seq: Option<u64>,
        frame: &[f32],
        mut first: Option<filter::Step>,
    ) -> Result<Processed, StreamError> {
        // A new stream's first step, made before anything is created, so a bad first frame
        // neither creates a stream nor evicts one.
        loop {
            let Some(slot) = self.touch(id) else {
                if first.is_none() {
                    first = Some(checked_step(&model.model, &RoleState::new(&model.model), frame)?);
                }
                if let Some(processed) = self.create(id, model, seq, frame, &mut first) {
                    self.enforce_capacity(id);
                    return Ok(processed);
                }
                // Another frame created the stream meanwhile: this one follows it.
                continue;
            };
            if slot.pending.fetch_add(1, Ordering::Relaxed) >= self.shared.config.max_pending {
                slot.pending.fetch_sub(1, Ordering::Relaxed);
                return Err(StreamError::Busy);
            }
            let _pending = Pending(&slot.pending);
            let mut state = lock(&slot.state);
            match &mut *state {
                SlotState::Live(stream) => return stream.submit(model, seq, frame),
                // Deleted or evicted while this frame waited: look it up again.
                SlotState::Gone => continue,
            }
        }
    }

    /// The model a stream is bound to, if it exists.
    pub fn model_of(&self, id: &StreamId) -> Option<Arc<CatalogModel>> {
        let slot = self.peek(id)?;
        let state = lock(&slot.state);
        match &*state {
            SlotState::Live(s) => Some(s.model.clone()),
            _ => None,
        }
    }

    pub fn summary(&self, id: &StreamId) -> Option<StreamSummary> {
        let slot = self.peek(id)?;
        let state = lock(&slot.state);
        match &*state {
            SlotState::Live(s) => Some(s.summary(id)),
            _ => None,
        }
    }

    /// The last frame's step, run again, for pictures and inspection.
    pub fn last_frame(&self, id: &StreamId) -> Option<LastFrame> {
        let slot = self.peek(id)?;
        let state = lock(&slot.state);
        match &*state {
            SlotState::Live(s) => s.last_frame(),
            _ => None,
        }
    }

    /// The slot without marking the stream as used.
    fn peek(&self, id: &StreamId) -> Option<Arc<Slot>> {
        lock(self.shard(id)).map.get(id).map(|e| e.slot.clone())
    }

    /// Forgets a stream; `false` when there was none.
    pub fn delete(&self, id: &StreamId) -> bool {
        let removed = {
            let mut shard = lock(self.shard(id));
            let removed = shard.map.remove(id);
            if let Some(entry) = &removed {
                shard.order.remove(&entry.tick);
            }
            removed
        };
        let Some(entry) = removed else { return false };
        self.shared.len.fetch_sub(1, Ordering::Relaxed);
        let mut state = lock(&entry.slot.state);
        let live = matches!(*state, SlotState::Live(_));
        *state = SlotState::Gone;
        live
    }

    /// Up to `limit` streams whose names sort after `after` (and start with `prefix`), in name
    /// order.
    pub fn list(&self, after: Option<&str>, prefix: Option<&str>, limit: usize) -> Vec<StreamSummary> {
        let mut slots: Vec<(StreamId, Arc<Slot>)> = Vec::new();
        for shard in self.shared.shards.iter() {
            let shard = lock(shard);
            slots.extend(
                shard
                    .map
                    .iter()
                    .filter(|(id, _)| after.is_none_or(|a| id.as_str() > a) && prefix.is_none_or(|p| id.as_str().starts_with(p)))
                    .map(|(id, e)| (id.clone(), e.slot.clone())),
            );
        }
        slots.sort_unstable_by(|a, b| a.0.cmp(&b.0));
        slots
            .iter()
            .filter_map(|(id, slot)| match &*lock(&slot.state) {
                SlotState::Live(s) => Some(s.summary(id)),
                _ => None,
            })
            .take(limit)
            .collect()
    }

    /// Evicts least recently used streams (never `keep`) while over capacity.
    fn enforce_capacity(&self, keep: &StreamId) {
        while self.len() > self.shared.config.max_streams {
            // The oldest stream is the oldest of the shards' oldest.
            let oldest = self
                .shared
                .shards
                .iter()
                .enumerate()
                .filter_map(|(i, s)| lock(s).order.iter().find(|(_, id)| *id != keep).map(|(t, _)| (*t, i)))
                .min();
            let Some((tick, shard)) = oldest else { return };
            if self.evict(shard, tick, Eviction::Capacity) {
                self.shared.counters.evicted_capacity.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Removes the stream with `tick` from `shard` if it is still there.
    fn evict(&self, shard: usize, tick: u64, why: Eviction) -> bool {
        let (id, entry) = {
            let mut shard = lock(&self.shared.shards[shard]);
            let Some(id) = shard.order.remove(&tick) else { return false };
            let entry = shard.map.remove(&id);
            (id, entry)
        };
        let Some(entry) = entry else { return false };
        self.shared.len.fetch_sub(1, Ordering::Relaxed);
        *lock(&entry.slot.state) = SlotState::Gone;
        if let Some(hook) = self.shared.on_evict.get() {
            hook(&id, why);
        }
        true
    }

    /// Forgets streams idle past the TTL and compacts those idle past `compact_after`.
    /// Returns how many were forgotten.
    pub fn sweep(&self) -> usize {
        let now = self.now_ms();
        let ttl_ms = self.shared.config.idle_ttl.as_millis() as u64;
        let compact_ms = self.shared.config.compact_after.as_millis() as u64;
        let mut forgotten = 0;
        for index in 0..SHARDS {
            let expired: Vec<u64> = {
                let shard = lock(&self.shared.shards[index]);
                shard
                    .order
                    .iter()
                    .map_while(|(tick, id)| shard.map.get(id).filter(|e| now.saturating_sub(e.seen_ms) >= ttl_ms).map(|_| *tick))
                    .collect()
            };
            forgotten += expired.into_iter().filter(|&tick| self.evict(index, tick, Eviction::Idle)).count();
            let mut shard = lock(&self.shared.shards[index]);
            let shard = &mut *shard;
            let mut compacted_below = shard.compacted_below;
            for (tick, id) in shard.order.range(shard.compacted_below..) {
                let Some(entry) = shard.map.get(id) else { continue };
                if now.saturating_sub(entry.seen_ms) < compact_ms {
                    break;
                }
                if let SlotState::Live(stream) = &mut *lock(&entry.slot.state) {
                    stream.next = None;
                }
                compacted_below = tick + 1;
            }
            shard.compacted_below = compacted_below;
        }
        self.shared.counters.evicted_idle.fetch_add(forgotten as u64, Ordering::Relaxed);
        forgotten
    }
}

#[cfg(test)]
mod tests;
