//! Stream state shared through Redis, so that any replica serves any frame of any stream.
//!
//! One key per stream, `expectd:{NAME}` (the braces are Redis Cluster's hash tag: a stream is
//! one key, so it lives on one node and a script may touch it), holding a hash of two fields:
//! `at`, `SEQ:EPOCH` (the stream's last seq, and a number drawn when the stream was created, so
//! that a deleted and re-created stream is never taken for the old one), and `rec`, the stream
//! as a snapshot record (`snapshot::encode_record`: the model's name and content hash, the seq
//! and counts, the state the last frame was stepped from and that frame, which is what a retry's
//! replay needs).
//!
//! Invariants:
//! - A frame is stepped by the same `Stream::submit` as in memory, from this replica's cached
//!   copy (else the record read), and answered only once a compare-and-set script has written
//!   its state on the `at` it was stepped from. A replica that lost the race gets the current
//!   record in the same reply and decides again, at most [`MAX_ATTEMPTS`] times.
//! - A frame that writes nothing (a replay, a refusal) is answered only after the same script
//!   confirms the `at`: a cache never answers for a stream that moved on or was deleted.
//! - Every round trip is bounded by [`ROUND_TRIP_TIMEOUT`]; a failed one steps nothing and is
//!   [`StreamError::StateUnavailable`].

use std::future::Future;
use std::num::NonZeroUsize;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use lru::LruCache;
use redis::aio::{ConnectionManager, ConnectionManagerConfig};
use redis::{Client, RedisError, Script, Value};

use super::snapshot::{decode_record, encode_record, record_summary, RecordError, SnapshotLoad};
use super::{
    checked_step, lock, Catalog, CatalogModel, LastFrame, Processed, Store, Stream, StreamError, StreamId, StreamSummary,
};
use crate::filter::RoleState;

/// Times a frame is decided again after another replica wrote its stream first.
pub const MAX_ATTEMPTS: usize = 32;
/// Longest wait for one Redis reply (or for a connection, while Redis is away).
pub const ROUND_TRIP_TIMEOUT: Duration = Duration::from_secs(1);

/// Compare-and-set on a stream's `at`. KEYS[1] the stream; ARGV: the `at` it was read at (''
/// for none), the new `at` and record ('' to write nothing, only confirm), the expiry in ms.
/// Returns 1 when the `at` matched (and the write was made), else the current `{at, rec}`, or
/// `{}` when there is no stream.
const COMPARE_AND_SET: &str = r"
local at = redis.call('HGET', KEYS[1], 'at')
if (at or '') ~= ARGV[1] then
  if at then return {at, redis.call('HGET', KEYS[1], 'rec')} end
  return {}
end
if ARGV[3] ~= '' then redis.call('HSET', KEYS[1], 'at', ARGV[2], 'rec', ARGV[3]) end
if at or ARGV[3] ~= '' then redis.call('PEXPIRE', KEYS[1], ARGV[4]) end
return 1
";

/// Hears of every round trip, conflict and error (the server's metrics; `stream` knows no
/// Prometheus).
pub trait Observer: Send + Sync {
    fn round_trip(&self, took: Duration);
    fn conflict(&self);
    /// `kind`: one of a few fixed names (`timeout`, `refused`, `io`, `server`, `corrupt`, `other`).
    fn error(&self, kind: &'static str);
}

/// For a one-off command, which reports no metrics.
pub struct Unobserved;

impl Observer for Unobserved {
    fn round_trip(&self, _: Duration) {}
    fn conflict(&self) {}
    fn error(&self, _: &'static str) {}
}

#[derive(Clone, Debug)]
pub struct RedisConfig {
    /// `redis://` or `rediss://`.
    pub url: String,
    /// A stream's key expires this long after its last write.
    pub idle_ttl: Duration,
    /// Streams whose state this replica keeps between frames.
    pub max_cached: usize,
}

#[derive(Debug, thiserror::Error)]
#[error("Redis: {0}")]
pub struct RedisSetupError(#[from] RedisError);

/// A cheap-to-clone handle on the shared state.
#[derive(Clone)]
pub struct RedisState {
    shared: Arc<Shared>,
}

struct Shared {
    connection: ConnectionManager,
    script: Script,
    config: RedisConfig,
    /// Least recently used out first when full.
    cache: Mutex<LruCache<StreamId, Cached>>,
    observer: Arc<dyn Observer>,
    /// The runtime the connection lives on: step threads block on it for their round trips.
    runtime: tokio::runtime::Handle,
}

/// This replica's copy of a stream as it was when last read or written here.
struct Cached {
    epoch: u64,
    stream: Stream,
}

impl Cached {
    fn at(&self) -> String {
        at(self.stream.last_seq, self.epoch)
    }
}

fn at(seq: u64, epoch: u64) -> String {
    format!("{seq}:{epoch:016x}")
}

fn key(id: &StreamId) -> String {
    format!("expectd:{{{}}}", id.as_str())
}

/// The reply of the compare-and-set script.
enum Swap {
    Done,
    /// The stream as it is now: its `at` and record, or `None` when there is none.
    Now(Option<(String, Vec<u8>)>),
}

/// A page of the listing: the streams and the cursor of the next page (`None`: the last).
pub type RedisPage = (Vec<StreamSummary>, Option<String>);

impl RedisState {
    /// Connects lazily (a replica starts while Redis is away, and is simply not ready); must be
    /// called on the runtime that will drive the connection.
    pub fn new(config: RedisConfig, observer: Arc<dyn Observer>) -> Result<Self, RedisSetupError> {
        let client = Client::open(config.url.as_str())?;
        let manager = ConnectionManagerConfig::new()
            .set_connection_timeout(Some(ROUND_TRIP_TIMEOUT))
            .set_response_timeout(Some(ROUND_TRIP_TIMEOUT))
            .set_number_of_retries(1)
            .set_max_delay(Duration::from_millis(200));
        let connection = ConnectionManager::new_lazy_with_config(client, manager)?;
        let capacity = NonZeroUsize::new(config.max_cached).unwrap_or(NonZeroUsize::MIN);
        Ok(RedisState {
            shared: Arc::new(Shared {
                connection,
                script: Script::new(COMPARE_AND_SET),
                config,
                cache: Mutex::new(LruCache::new(capacity)),
                observer,
                runtime: tokio::runtime::Handle::current(),
            }),
        })
    }

    /// Streams cached on this replica.
    pub fn cached(&self) -> usize {
        lock(&self.shared.cache).len()
    }

    /// One round trip, timed, bounded and counted.
    async fn round_trip<T>(&self, call: impl Future<Output = Result<T, RedisError>>) -> Result<T, StreamError> {
        let start = Instant::now();
        let outcome = tokio::time::timeout(ROUND_TRIP_TIMEOUT, call).await;
        self.shared.observer.round_trip(start.elapsed());
        let error = match outcome {
            Ok(Ok(value)) => return Ok(value),
            Ok(Err(e)) => e,
            Err(_) => {
                self.shared.observer.error("timeout");
                return Err(StreamError::StateUnavailable("no reply from Redis in time".into()));
            }
        };
        let kind = if error.is_timeout() {
            "timeout"
        } else if error.is_connection_refusal() {
            "refused"
        } else if error.is_io_error() || error.is_connection_dropped() {
            "io"
        } else if matches!(error.kind(), redis::ErrorKind::Server(_)) {
            "server"
        } else {
            "other"
        };
        self.shared.observer.error(kind);
        Err(StreamError::StateUnavailable(error.to_string()))
    }

    /// Whether Redis answers a PING now.
    pub async fn reachable(&self) -> bool {
        let mut c = self.shared.connection.clone();
        self.round_trip(async move { redis::cmd("PING").query_async::<String>(&mut c).await }).await.is_ok()
    }

    async fn swap(&self, id: &StreamId, expected: &str, new_at: &str, record: &[u8]) -> Result<Swap, StreamError> {
        let ttl_ms = (self.shared.config.idle_ttl.as_millis() as u64).max(1);
        let mut c = self.shared.connection.clone();
        let mut call = self.shared.script.key(key(id));
        call.arg(expected).arg(new_at).arg(record).arg(ttl_ms);
        let reply: Value = self.round_trip(async move { call.invoke_async(&mut c).await }).await?;
        match reply {
            Value::Int(1) => Ok(Swap::Done),
            Value::Array(items) if items.is_empty() => Ok(Swap::Now(None)),
            Value::Array(items) => match <[Value; 2]>::try_from(items) {
                Ok([Value::BulkString(at), Value::BulkString(record)]) => match String::from_utf8(at) {
                    Ok(at) => Ok(Swap::Now(Some((at, record)))),
                    Err(_) => Err(self.corrupt(id, "its seq field is not text")),
                },
                _ => Err(self.corrupt(id, "its fields are missing")),
            },
            _ => Err(self.corrupt(id, "the script's reply has an unknown shape")),
        }
    }

    /// The stream's `at` and record, or `None` when there is none.
    async fn read(&self, id: &StreamId) -> Result<Option<(String, Vec<u8>)>, StreamError> {
        // Confirming an `at` no stream can have returns the stream as it is.
        match self.swap(id, "-", "", &[]).await? {
            Swap::Now(now) => Ok(now),
            Swap::Done => Err(self.corrupt(id, "its seq field is empty")),
        }
    }

    fn corrupt(&self, id: &StreamId, what: &str) -> StreamError {
        self.shared.observer.error("corrupt");
        StreamError::StateUnavailable(format!("stream {:?} in Redis is corrupt: {what}", id.as_str()))
    }

    /// A record read from Redis, as a stream of this replica's catalogue.
    fn decode(&self, id: &StreamId, at: &str, record: &[u8], catalog: &Catalog) -> Result<Cached, StreamError> {
        let epoch = at.split_once(':').and_then(|(_, e)| u64::from_str_radix(e, 16).ok());
        let Some(epoch) = epoch else { return Err(self.corrupt(id, "its seq field is malformed")) };
        match decode_record(record, catalog) {
            Ok((_, stream)) => Ok(Cached { epoch, stream }),
            Err(RecordError::Model { model, held, bound }) => {
                Err(StreamError::ModelMismatch { model, held: held.unwrap_or_else(|| "none".into()), bound })
            }
            Err(RecordError::Corrupt(what)) => Err(self.corrupt(id, &what)),
        }
    }

    /// A cached stream is only a saved read, never the truth: the least recently stepped one
    /// makes room when the cache is full.
    fn remember(&self, id: &StreamId, cached: Cached) {
        lock(&self.shared.cache).put(id.clone(), cached);
    }

    /// [`RedisState::submit_async`] from a step thread (not an async worker).
    pub fn submit(
        &self,
        id: &StreamId,
        model: &Arc<CatalogModel>,
        may_create: bool,
        seq: Option<u64>,
        frame: &[f32],
        catalog: &Catalog,
    ) -> Result<Processed, StreamError> {
        self.shared.runtime.block_on(self.submit_async(id, model, may_create, seq, frame, catalog))
    }

    /// Starts stream `id` again with this frame, as `Store::restart` does: checked first (a
    /// refused frame leaves the stream as it was), then the key removed and the stream started
    /// anew; from a step thread.
    pub fn restart(
        &self,
        id: &StreamId,
        model: &Arc<CatalogModel>,
        seq: Option<u64>,
        frame: &[f32],
        catalog: &Catalog,
    ) -> Result<Processed, StreamError> {
        checked_step(&model.model, &RoleState::new(&model.model), frame)?;
        self.shared.runtime.block_on(async {
            self.delete(id).await?;
            self.submit_async(id, model, true, seq, frame, catalog).await
        })
    }

    /// Runs one frame of stream `id` through `model`, as `Store::submit` does, with the state in
    /// Redis (see the module notes). `may_create`: the frame named its model, so it may start
    /// the stream.
    pub async fn submit_async(
        &self,
        id: &StreamId,
        model: &Arc<CatalogModel>,
        may_create: bool,
        seq: Option<u64>,
        frame: &[f32],
        catalog: &Catalog,
    ) -> Result<Processed, StreamError> {
        // Taken out while this frame works on it: a second frame of the stream here reads Redis.
        let taken = lock(&self.shared.cache).pop(id);
        let mut view = match taken {
            Some(cached) => Some(cached),
            None => self.read(id).await?.map(|(at, rec)| self.decode(id, &at, &rec, catalog)).transpose()?,
        };
        for _ in 0..MAX_ATTEMPTS {
            let now = match view.take() {
                None => {
                    if !may_create {
                        return Err(StreamError::ModelRequired);
                    }
                    let first = checked_step(&model.model, &RoleState::new(&model.model), frame)?;
                    let (stream, processed) = Stream::started(model, seq, frame, first);
                    let cached = Cached { epoch: rand::random(), stream };
                    match self.swap(id, "", &cached.at(), &self.encode(id, &cached)?).await? {
                        Swap::Done => {
                            self.remember(id, cached);
                            return Ok(processed);
                        }
                        Swap::Now(now) => now,
                    }
                }
                Some(mut cached) => {
                    let from = cached.at();
                    let outcome = cached.stream.submit(model, seq, frame);
                    let (new_at, record) = match &outcome {
                        Ok(p) if !p.replayed => (cached.at(), self.encode(id, &cached)?),
                        // Nothing to write: confirm that the answer was given from the stream as it is.
                        _ => (String::new(), Vec::new()),
                    };
                    match self.swap(id, &from, &new_at, &record).await? {
                        Swap::Done => {
                            self.remember(id, cached);
                            return outcome;
                        }
                        Swap::Now(now) => now,
                    }
                }
            };
            self.shared.observer.conflict();
            view = now.map(|(at, rec)| self.decode(id, &at, &rec, catalog)).transpose()?;
        }
        Err(StreamError::Contended)
    }

    fn encode(&self, id: &StreamId, cached: &Cached) -> Result<Vec<u8>, StreamError> {
        encode_record(id, &cached.stream).map_err(|e| StreamError::StateUnavailable(format!("encoding the stream: {e}")))
    }

    /// The model stream `id` is bound to, if it exists (from the cache when this replica has it:
    /// the frame's own round trip then checks it).
    pub fn model_of(&self, id: &StreamId, catalog: &Catalog) -> Result<Option<Arc<CatalogModel>>, StreamError> {
        if let Some(cached) = lock(&self.shared.cache).peek(id) {
            return Ok(Some(cached.stream.model.clone()));
        }
        self.shared.runtime.block_on(async {
            match self.read(id).await? {
                Some((at, rec)) => Ok(Some(self.decode(id, &at, &rec, catalog)?.stream.model)),
                None => Ok(None),
            }
        })
    }

    pub async fn summary(&self, id: &StreamId) -> Result<Option<StreamSummary>, StreamError> {
        match self.read(id).await? {
            Some((_, rec)) => record_summary(&rec).map(Some).ok_or_else(|| self.corrupt(id, "its record does not decode")),
            None => Ok(None),
        }
    }

    /// The last frame's step, run again, for pictures and inspection.
    pub async fn last_frame(&self, id: &StreamId, catalog: &Catalog) -> Result<Option<LastFrame>, StreamError> {
        match self.read(id).await? {
            Some((at, rec)) => Ok(self.decode(id, &at, &rec, catalog)?.stream.last_frame()),
            None => Ok(None),
        }
    }

    /// Removes the stream's key (every replica's next frame of it finds it gone); `false` when
    /// there was none.
    pub async fn delete(&self, id: &StreamId) -> Result<bool, StreamError> {
        lock(&self.shared.cache).pop(id);
        let mut c = self.shared.connection.clone();
        let k = key(id);
        let removed: u64 = self.round_trip(async move { redis::cmd("DEL").arg(k).query_async(&mut c).await }).await?;
        Ok(removed > 0)
    }

    /// One SCAN batch from `cursor` of the keys matching `pattern`, with their records (a key
    /// deleted since has none), and the next cursor (0: done).
    async fn scan(&self, cursor: u64, pattern: &str, count: usize) -> Result<(u64, Vec<Vec<u8>>), StreamError> {
        let mut c = self.shared.connection.clone();
        let scan = redis::cmd("SCAN").arg(cursor).arg("MATCH").arg(pattern).arg("COUNT").arg(count).to_owned();
        let (next, keys): (u64, Vec<String>) = self.round_trip(async move { scan.query_async(&mut c).await }).await?;
        if keys.is_empty() {
            return Ok((next, Vec::new()));
        }
        let mut pipe = redis::pipe();
        for k in &keys {
            pipe.cmd("HGET").arg(k).arg("rec");
        }
        let mut c = self.shared.connection.clone();
        let records: Vec<Option<Vec<u8>>> = self.round_trip(async move { pipe.query_async(&mut c).await }).await?;
        Ok((next, records.into_iter().flatten().collect()))
    }

    /// One page of streams (whose names start with `prefix`), from SCAN cursor `after` (the
    /// previous page's `next`; none for the first). A page ends with a SCAN batch, so it holds
    /// at least `limit` streams unless it is the last, and may hold a batch's few more.
    pub async fn list(&self, after: Option<&str>, prefix: Option<&str>, limit: usize) -> Result<RedisPage, StreamError> {
        let mut cursor: u64 = match after {
            None => 0,
            Some(a) => a.parse().map_err(|_| StreamError::BadCursor(a.to_string()))?,
        };
        let pattern = format!("expectd:{{{}*", prefix.unwrap_or(""));
        let mut summaries = Vec::new();
        loop {
            let (next, records) = self.scan(cursor, &pattern, limit).await?;
            // A record that does not decode is left out of the listing (a frame to it says why).
            summaries.extend(records.iter().filter_map(|r| record_summary(r)));
            cursor = next;
            if cursor == 0 || summaries.len() >= limit {
                break;
            }
        }
        summaries.sort_by(|a, b| a.id.cmp(&b.id));
        Ok((summaries, (cursor != 0).then(|| cursor.to_string())))
    }

    /// Every stream's record.
    pub async fn records(&self) -> Result<Vec<Vec<u8>>, StreamError> {
        let (mut cursor, mut all) = (0, Vec::new());
        loop {
            let (next, records) = self.scan(cursor, "expectd:{*", 1000).await?;
            all.extend(records);
            cursor = next;
            if cursor == 0 {
                return Ok(all);
            }
        }
    }

    /// Copies every stream of `store` into Redis, leaving alone those already there; returns
    /// how many were copied and how many were there.
    pub async fn import(&self, store: &Store) -> Result<(usize, usize), StreamError> {
        let records = store.records().map_err(|e| StreamError::StateUnavailable(format!("encoding a stream: {e}")))?;
        let (mut copied, mut present) = (0, 0);
        for (id, seq, record) in records {
            match self.swap(&id, "", &at(seq, rand::random()), &record).await? {
                Swap::Done => copied += 1,
                Swap::Now(_) => present += 1,
            }
        }
        Ok((copied, present))
    }

    /// Every stream in Redis whose model `catalog` serves at the same version, into `store` (as
    /// a snapshot's are loaded: the most recent `--max-streams`).
    pub async fn export(&self, store: &Store, catalog: &Catalog) -> Result<SnapshotLoad, StreamError> {
        let (mut streams, mut dropped) = (Vec::new(), 0);
        for record in self.records().await? {
            match decode_record(&record, catalog) {
                Ok(stream) => streams.push(stream),
                Err(_) => dropped += 1,
            }
        }
        Ok(store.insert_restored(streams, dropped))
    }
}
