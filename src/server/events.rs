//! Server-Sent Events: what happens to the streams, for pages that watch them.
//!
//! - `GET /v1/streams/{stream}/events`: one `step` event per stepped frame of that stream (seq,
//!   gap, task output without a position's `units`, fault score, statistic, alarm; a one-row
//!   model's arrays too, to plot),
//!   then `deleted` or `evicted` when it goes.
//! - `GET /v1/events`: `created`, `stepped`, `deleted`, `evicted` for the overview; `stepped` is
//!   coalesced by a flusher to one per stream per [`FLUSH_EVERY`].
//!
//! Each channel numbers its events (`id:`) and keeps the last [`RING`] of them, so a client that
//! reconnects with `Last-Event-ID` gets what it missed while the ring still holds it. A channel
//! is a `tokio::sync::broadcast`: the publisher never waits, and a subscriber that falls more
//! than the buffer behind skips ahead and is sent a `lagged` event saying how many it missed.
//! Nothing is built, kept or sent while nobody watches: the publishers check an atomic count
//! first. A stream's channel outlives its last subscriber by [`RESUME_WINDOW`], so a page that
//! reconnects can resume.
//!
//! Events of one stream are in step order when its frames come one at a time (as the seq rules
//! expect); frames of one stream sent concurrently may be published in either order, and each
//! event carries its seq.

use std::collections::{HashMap, VecDeque};
use std::convert::Infallible;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, RwLock};
use std::time::{Duration, Instant};

use axum::body::Body;
use axum::extract::State;
use axum::http::header;
use axum::http::HeaderMap;
use axum::response::{IntoResponse, Response};
use axum::Extension;
use bytes::{Bytes, BytesMut};
use futures_util::stream;
use serde::Serialize;
use tokio::sync::{broadcast, watch};

use super::app::{stopped, App};
use super::codec::OutputWire;
use super::error::ApiError;
use super::extract::StreamPath;
use super::metrics::FAULT_ALARM_SCORE;
use super::wire::StreamWire;
use crate::auth::Principal;
use crate::filter::Model;
use crate::stream::{Eviction, Processed, StreamId, StreamSummary};

/// Events each channel keeps for `Last-Event-ID`.
pub const RING: usize = 512;
/// A subscriber's shortest wait between wake-ups: a page needs no more than 30 updates a second
/// (it fetches images at 15), and waking once per event of a stream stepped thousands of times
/// a second cost the steps 29% of their throughput (measured 2026-12-24, before pacing).
pub const PACE: Duration = Duration::from_millis(33);
/// How often the overview's `stepped` events are sent (each stream at most once).
pub const FLUSH_EVERY: Duration = Duration::from_millis(250);
/// How long a stream's channel is kept after its last subscriber left.
pub const RESUME_WINDOW: Duration = Duration::from_secs(60);
/// A comment line this often keeps proxies from closing a quiet stream.
pub const KEEP_ALIVE: Duration = Duration::from_secs(15);
/// A one-row model (a trace) sends its arrays with each step when they are at most this long.
const MAX_TRACE: usize = 1024;
/// A subscriber's longest write: more waiting events go in the next.
const MAX_WRITE: usize = 256 * 1024;

/// One event as it goes out: the same text for every subscriber.
#[derive(Debug)]
pub struct Event {
    pub id: u64,
    pub kind: &'static str,
    pub stream: StreamId,
    pub data: String,
}

/// Who is watching which stream, and the channels they watch. Cheap to clone.
#[derive(Clone)]
pub struct Events {
    inner: Arc<Inner>,
}

struct Inner {
    epoch: Instant,
    buffer: usize,
    overview: Arc<Channel>,
    streams: RwLock<HashMap<StreamId, Arc<Channel>>>,
    /// Entries of `streams`: zero means no stream is watched, without taking the lock.
    watched: AtomicUsize,
    /// Streams stepped since the last flush, and whether each was created meanwhile.
    dirty: Mutex<HashMap<StreamId, bool>>,
}

struct Channel {
    tx: broadcast::Sender<Arc<Event>>,
    ring: Mutex<Ring>,
    subscribers: AtomicUsize,
    /// Milliseconds since the epoch when the last subscriber left.
    left_ms: AtomicU64,
}

#[derive(Default)]
struct Ring {
    next_id: u64,
    events: VecDeque<Arc<Event>>,
}

/// What a subscriber is sent before the live events.
struct Backlog {
    missed: u64,
    events: Vec<Arc<Event>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl Channel {
    fn new(buffer: usize, now_ms: u64) -> Channel {
        Channel {
            tx: broadcast::channel(buffer).0,
            ring: Mutex::new(Ring { next_id: 1, events: VecDeque::new() }),
            subscribers: AtomicUsize::new(0),
            left_ms: AtomicU64::new(now_ms),
        }
    }

    /// Watched now, or recently enough that a page may come back for what it missed.
    fn active(&self, now_ms: u64) -> bool {
        self.subscribers.load(Ordering::Relaxed) > 0
            || now_ms.saturating_sub(self.left_ms.load(Ordering::Relaxed)) < RESUME_WINDOW.as_millis() as u64
    }

    fn publish(&self, kind: &'static str, stream: &StreamId, data: String) {
        // Numbered and sent under the ring's lock, so ids go out in order and a subscriber
        // joining meanwhile sees each event exactly once (backlog or live).
        let mut ring = lock(&self.ring);
        let event = Arc::new(Event { id: ring.next_id, kind, stream: stream.clone(), data });
        ring.next_id += 1;
        if ring.events.len() == RING {
            ring.events.pop_front();
        }
        ring.events.push_back(event.clone());
        let _ = self.tx.send(event);
    }

    /// A receiver, and the ring's events after `last_id` (none without one).
    fn subscribe(self: &Arc<Self>, last_id: Option<u64>) -> (broadcast::Receiver<Arc<Event>>, Backlog) {
        let ring = lock(&self.ring);
        let rx = self.tx.subscribe();
        self.subscribers.fetch_add(1, Ordering::Relaxed);
        let backlog = match last_id {
            // An id from a channel since replaced (the stream was deleted): nothing to resume.
            Some(last) if last < ring.next_id => {
                let oldest = ring.events.front().map_or(ring.next_id, |e| e.id);
                Backlog {
                    missed: oldest.saturating_sub(last + 1),
                    events: ring.events.iter().filter(|e| e.id > last).cloned().collect(),
                }
            }
            _ => Backlog { missed: 0, events: Vec::new() },
        };
        (rx, backlog)
    }
}

impl Events {
    /// `buffer`: events a subscriber may fall behind before it skips ahead.
    pub fn new(buffer: usize) -> Events {
        let buffer = buffer.max(1);
        Events {
            inner: Arc::new(Inner {
                epoch: Instant::now(),
                buffer,
                overview: Arc::new(Channel::new(buffer, 0)),
                streams: RwLock::new(HashMap::new()),
                watched: AtomicUsize::new(0),
                dirty: Mutex::new(HashMap::new()),
            }),
        }
    }

    fn now_ms(&self) -> u64 {
        self.inner.epoch.elapsed().as_millis() as u64 + RESUME_WINDOW.as_millis() as u64
    }

    /// The overview is watched (or was, recently).
    pub fn overview_watched(&self) -> bool {
        self.inner.overview.active(self.now_ms())
    }

    fn stream_channel(&self, id: &StreamId) -> Option<Arc<Channel>> {
        if self.inner.watched.load(Ordering::Relaxed) == 0 {
            return None;
        }
        let streams = self.inner.streams.read().unwrap_or_else(std::sync::PoisonError::into_inner);
        streams.get(id).filter(|c| c.active(self.now_ms())).cloned()
    }

    /// After a frame of stream `id` stepped (not a replay); `processed.created` marks its first.
    pub fn stepped(&self, id: &StreamId, model: &Model, frame: &[f32], processed: &Processed) {
        if let Some(channel) = self.stream_channel(id) {
            if let Ok(data) = serde_json::to_string(&StepEvent::new(id, model, frame, processed)) {
                channel.publish("step", id, data);
            }
        }
        if self.overview_watched() {
            let mut dirty = lock(&self.inner.dirty);
            *dirty.entry(id.clone()).or_insert(false) |= processed.created;
        }
    }

    /// A stream deleted through the API or evicted by the store.
    pub fn removed(&self, id: &StreamId, why: Removal) {
        let kind = why.name();
        let data = match why.reason() {
            Some(reason) => serde_json::json!({ "stream": id.as_str(), "reason": reason }),
            None => serde_json::json!({ "stream": id.as_str() }),
        }
        .to_string();
        if self.inner.watched.load(Ordering::Relaxed) > 0 {
            let removed = self.inner.streams.write().unwrap_or_else(std::sync::PoisonError::into_inner).remove(id);
            if let Some(channel) = removed {
                self.inner.watched.fetch_sub(1, Ordering::Relaxed);
                channel.publish(kind, id, data.clone());
            }
        }
        if self.overview_watched() {
            lock(&self.inner.dirty).remove(id);
            self.inner.overview.publish(kind, id, data);
        }
    }

    /// The streams stepped since the last call, each with whether it was new, for [`Events::flush`].
    pub fn take_stepped(&self) -> Vec<(StreamId, bool)> {
        std::mem::take(&mut *lock(&self.inner.dirty)).into_iter().collect()
    }

    /// Sends the overview's coalesced `created` / `stepped` events, one per summary of a
    /// stream that [`Events::take_stepped`] gave, and forgets stream channels nobody came back to.
    pub fn flush(&self, stepped: Vec<(StreamId, bool, StreamSummary)>) {
        for (id, created, s) in stepped {
            let data = serde_json::to_string(&SummaryEvent {
                alarm: s.last_fault_score >= FAULT_ALARM_SCORE,
                summary: StreamWire::from(&s),
            });
            if let Ok(data) = data {
                self.inner.overview.publish(if created { "created" } else { "stepped" }, &id, data);
            }
        }
        if self.inner.watched.load(Ordering::Relaxed) > 0 {
            let now = self.now_ms();
            let mut streams = self.inner.streams.write().unwrap_or_else(std::sync::PoisonError::into_inner);
            let before = streams.len();
            streams.retain(|_, c| c.active(now));
            self.inner.watched.fetch_sub(before - streams.len(), Ordering::Relaxed);
        }
    }

    fn subscribe_stream(&self, id: &StreamId, last_id: Option<u64>) -> Subscription {
        let now = self.now_ms();
        let channel = {
            let mut streams = self.inner.streams.write().unwrap_or_else(std::sync::PoisonError::into_inner);
            streams
                .entry(id.clone())
                .or_insert_with(|| {
                    self.inner.watched.fetch_add(1, Ordering::Relaxed);
                    Arc::new(Channel::new(self.inner.buffer, now))
                })
                .clone()
        };
        Subscription::new(self.clone(), channel, last_id, None, true)
    }

    fn subscribe_overview(&self, last_id: Option<u64>, prefix: Option<String>) -> Subscription {
        Subscription::new(self.clone(), self.inner.overview.clone(), last_id, prefix, false)
    }
}

/// Why a stream went.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Removal {
    Deleted,
    Evicted(Eviction),
}

impl Removal {
    fn name(self) -> &'static str {
        match self {
            Removal::Deleted => "deleted",
            Removal::Evicted(_) => "evicted",
        }
    }

    fn reason(self) -> Option<&'static str> {
        match self {
            Removal::Deleted => None,
            Removal::Evicted(Eviction::Idle) => Some("idle"),
            Removal::Evicted(Eviction::Capacity) => Some("capacity"),
        }
    }
}

/// A `step` event's data.
#[derive(Serialize)]
struct StepEvent<'a> {
    stream: &'a str,
    seq: u64,
    gap: bool,
    output: OutputWire<'a>,
    fault_score: f32,
    /// What the fault score was made of: an unlabelled judge's statistic, as the reply gives
    /// it, else the frame's mean difference from its expectation (`null` without one).
    statistic: Option<f32>,
    alarm: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    trace: Option<TraceWire<'a>>,
}

/// A trace's input, expectation and difference, for plotting.
#[derive(Serialize)]
struct TraceWire<'a> {
    input: &'a [f32],
    expectation: Option<&'a [f32]>,
    difference: Option<&'a [f32]>,
}

impl<'a> StepEvent<'a> {
    fn new(id: &'a StreamId, model: &'a Model, frame: &'a [f32], processed: &'a Processed) -> Self {
        let result = &processed.result;
        let trace = (model.shape().rows() == 1 && frame.len() <= MAX_TRACE).then_some(TraceWire {
            input: frame,
            expectation: result.expectation.as_deref(),
            difference: result.difference.as_deref(),
        });
        StepEvent {
            stream: id.as_str(),
            seq: processed.seq,
            gap: processed.gap,
            output: OutputWire::of(model, result).without_units(),
            fault_score: result.fault_score,
            statistic: result.statistic.or_else(|| result.mean_difference()),
            alarm: result.fault_score >= FAULT_ALARM_SCORE,
            trace,
        }
    }
}

/// A `created` / `stepped` event's data: the stream's summary, as `GET /v1/streams` lists it.
#[derive(Serialize)]
struct SummaryEvent<'a> {
    #[serde(flatten)]
    summary: StreamWire<'a>,
    alarm: bool,
}

/// One subscriber: counted on its channel while it lives.
struct Subscription {
    events: Events,
    channel: Arc<Channel>,
    rx: broadcast::Receiver<Arc<Event>>,
    backlog: VecDeque<Arc<Event>>,
    missed: u64,
    /// Only this prefix's streams (a token bound to one).
    prefix: Option<String>,
    /// A stream's subscription ends with the stream.
    ends_with_stream: bool,
    done: bool,
    /// When this subscriber last had to wait for an event: it waits again no sooner than
    /// [`PACE`] after, so a busy stream wakes it at most that often, each time for everything
    /// published meanwhile (one write), not once per event.
    woke: Option<Instant>,
}

impl Subscription {
    fn new(events: Events, channel: Arc<Channel>, last_id: Option<u64>, prefix: Option<String>, ends: bool) -> Self {
        let (rx, backlog) = channel.subscribe(last_id);
        Subscription {
            events,
            channel,
            rx,
            backlog: backlog.events.into(),
            missed: backlog.missed,
            prefix,
            ends_with_stream: ends,
            done: false,
            woke: None,
        }
    }

    fn sees(&self, event: &Event) -> bool {
        self.prefix.as_deref().is_none_or(|p| event.stream.as_str().starts_with(p))
    }

    /// The next events to send, as SSE text: waits (at most once per [`PACE`]) for the first,
    /// then takes what has already arrived, up to [`MAX_WRITE`] bytes, so that a busy stream
    /// costs its watcher one write per wake-up; `None` when the subscription is over.
    async fn next_batch(&mut self) -> Option<Bytes> {
        let mut out = BytesMut::new();
        while !self.done && out.len() < MAX_WRITE {
            if self.missed > 0 {
                let missed = std::mem::take(&mut self.missed);
                write_event(&mut out, None, "lagged", &format!("{{\"missed\":{missed}}}"));
                continue;
            }
            let next = match self.backlog.pop_front() {
                Some(e) => Ok(e),
                None if out.is_empty() => self.paced_recv().await,
                None => match self.rx.try_recv() {
                    Ok(e) => Ok(e),
                    Err(broadcast::error::TryRecvError::Lagged(n)) => Err(broadcast::error::RecvError::Lagged(n)),
                    // Nothing more yet (or the channel closed): send what there is.
                    Err(_) => break,
                },
            };
            let event = match next {
                Ok(e) => e,
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    self.missed = n;
                    continue;
                }
                Err(broadcast::error::RecvError::Closed) => break,
            };
            if !self.sees(&event) {
                continue;
            }
            self.done = self.ends_with_stream && event.kind != "step";
            write_event(&mut out, Some(event.id), event.kind, &event.data);
        }
        (!out.is_empty()).then(|| out.freeze())
    }
}

/// One event in the SSE format (`data` is one line: compact JSON).
fn write_event(out: &mut BytesMut, id: Option<u64>, kind: &str, data: &str) {
    use std::fmt::Write as _;
    if let Some(id) = id {
        let _ = writeln!(out, "id: {id}");
    }
    let _ = write!(out, "event: {kind}\ndata: {data}\n\n");
}

impl Subscription {
    /// The next published event, waiting at most once per [`PACE`].
    async fn paced_recv(&mut self) -> Result<Arc<Event>, broadcast::error::RecvError> {
        if self.rx.is_empty() {
            if let Some(woke) = self.woke {
                tokio::time::sleep_until((woke + PACE).into()).await;
            }
            if self.rx.is_empty() {
                let event = self.rx.recv().await;
                self.woke = Some(Instant::now());
                return event;
            }
        }
        self.rx.recv().await
    }
}

impl Drop for Subscription {
    fn drop(&mut self) {
        self.channel.left_ms.store(self.events.now_ms(), Ordering::Relaxed);
        self.channel.subscribers.fetch_sub(1, Ordering::Relaxed);
    }
}

/// The subscription as an SSE body, ending at shutdown; a comment line after [`KEEP_ALIVE`]
/// without events.
fn sse(subscription: Subscription, stopping: watch::Receiver<bool>) -> Response {
    let batches = stream::unfold((subscription, stopping), |(mut sub, stopping)| async move {
        let next = tokio::select! {
            next = tokio::time::timeout(KEEP_ALIVE, sub.next_batch()) => next.unwrap_or(Some(Bytes::from_static(b":\n\n"))),
            () = stopped(stopping.clone()) => None,
        };
        next.map(|batch| (Ok::<_, Infallible>(batch), (sub, stopping)))
    });
    ([(header::CONTENT_TYPE, "text/event-stream"), (header::CACHE_CONTROL, "no-cache")], Body::from_stream(batches))
        .into_response()
}

/// `Last-Event-ID`, if it is a number (anything else starts afresh, as with none).
fn last_event_id(headers: &HeaderMap) -> Option<u64> {
    headers.get("last-event-id")?.to_str().ok()?.trim().parse().ok()
}

/// `GET /v1/streams/{stream}/events`.
pub async fn stream_events(
    State(app): State<Arc<App>>,
    StreamPath(id): StreamPath,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    if app.store.summary(&id).await?.is_none() {
        return Err(ApiError::StreamNotFound(id.as_str().to_string()));
    }
    let subscription = app.events.subscribe_stream(&id, last_event_id(&headers));
    Ok(sse(subscription, app.shutdown.clone()))
}

/// `GET /v1/events`: a token bound to a prefix is sent only its streams' events.
pub async fn overview_events(
    State(app): State<Arc<App>>,
    principal: Option<Extension<Principal>>,
    headers: HeaderMap,
) -> Response {
    let prefix = principal.as_ref().and_then(|Extension(p)| p.prefix()).map(String::from);
    sse(app.events.subscribe_overview(last_event_id(&headers), prefix), app.shutdown.clone())
}

/// Sends the overview's coalesced events every [`FLUSH_EVERY`] until shutdown.
pub async fn flush_every(app: Arc<App>, stopping: watch::Receiver<bool>) {
    let mut tick = tokio::time::interval(FLUSH_EVERY);
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            () = stopped(stopping.clone()) => return,
        }
        // The summaries are looked up outside the events' locks (with Redis, a round trip each).
        let mut stepped = Vec::new();
        for (id, created) in app.events.take_stepped() {
            if let Ok(Some(summary)) = app.store.summary(&id).await {
                stepped.push((id, created, summary));
            }
        }
        app.events.flush(stepped);
    }
}
