//! Prometheus metrics. Each server owns its recorder (no global one), so several servers can run
//! in one process, as the tests do. Labels are bounded: the matched route template, the method,
//! the status, the model name, the transport and the error code, never a stream name.

use std::collections::HashMap;
use std::sync::atomic::Ordering;
use std::sync::Arc;

use metrics::{Counter, Gauge, Histogram, Key, Label, Metadata, Recorder};
use metrics_exporter_prometheus::{PrometheusBuilder, PrometheusHandle, PrometheusRecorder};

use crate::stream::redis::Observer;
use crate::stream::{Catalog, Streams};

/// A frame whose fault score reaches this counts as a fault alarm.
pub const FAULT_ALARM_SCORE: f32 = 0.99;

/// Latency buckets in seconds: 50 µs to 5 s.
const BUCKETS: &[f64] = &[0.00005, 0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 5.0];

static METADATA: Metadata<'static> = Metadata::new(module_path!(), metrics::Level::INFO, Some(module_path!()));

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Transport {
    Http,
    WebSocket,
    /// The Open Inference Protocol's gRPC service (its REST routes count as `Http`).
    Grpc,
}

impl Transport {
    fn name(self) -> &'static str {
        match self {
            Transport::Http => "http",
            Transport::WebSocket => "ws",
            Transport::Grpc => "grpc",
        }
    }
}

/// Per-model handles, registered once so the frame path does no key lookups.
struct ModelCounters {
    http_frames: Counter,
    ws_frames: Counter,
    grpc_frames: Counter,
    alarms: Counter,
}

pub struct Metrics {
    recorder: PrometheusRecorder,
    handle: PrometheusHandle,
    models: HashMap<String, ModelCounters>,
    ws_message_seconds: Histogram,
    ws_connections: Gauge,
    active_streams: Gauge,
    step_queue: Gauge,
    evicted_idle: Counter,
    evicted_capacity: Counter,
    snapshots_written: Counter,
    snapshots_failed: Counter,
    snapshot_last_success: Gauge,
}

impl Metrics {
    pub fn new(catalog: &Catalog) -> Result<Self, String> {
        let recorder = PrometheusBuilder::new().set_buckets(BUCKETS).map_err(|e| e.to_string())?.build_recorder();
        let handle = recorder.handle();
        let counter =
            |name: &'static str, labels: Vec<Label>| recorder.register_counter(&Key::from_parts(name, labels), &METADATA);
        let models = catalog
            .iter()
            .map(|m| {
                let name = m.model.name().to_string();
                let frames = |transport: Transport| {
                    counter(
                        "expectd_frames_total",
                        vec![Label::new("model", name.clone()), Label::new("transport", transport.name())],
                    )
                };
                let counters = ModelCounters {
                    http_frames: frames(Transport::Http),
                    ws_frames: frames(Transport::WebSocket),
                    grpc_frames: frames(Transport::Grpc),
                    alarms: counter("expectd_fault_alarms_total", vec![Label::new("model", name.clone())]),
                };
                (name, counters)
            })
            .collect();
        let evicted = |reason: &'static str| counter("expectd_stream_evictions_total", vec![Label::new("reason", reason)]);
        let snapshots = |result: &'static str| counter("expectd_snapshots_total", vec![Label::new("result", result)]);
        Ok(Metrics {
            models,
            ws_message_seconds: recorder.register_histogram(&Key::from_name("expectd_ws_message_duration_seconds"), &METADATA),
            ws_connections: recorder.register_gauge(&Key::from_name("expectd_ws_connections"), &METADATA),
            active_streams: recorder.register_gauge(&Key::from_name("expectd_active_streams"), &METADATA),
            step_queue: recorder.register_gauge(&Key::from_name("expectd_step_queue"), &METADATA),
            evicted_idle: evicted("idle"),
            evicted_capacity: evicted("capacity"),
            snapshots_written: snapshots("ok"),
            snapshots_failed: snapshots("error"),
            snapshot_last_success: recorder
                .register_gauge(&Key::from_name("expectd_snapshot_last_success_timestamp_seconds"), &METADATA),
            recorder,
            handle,
        })
    }

    /// A frame that was stepped (not a replayed retry).
    pub fn frame(&self, model: &str, transport: Transport, fault_score: f32) {
        if let Some(c) = self.models.get(model) {
            match transport {
                Transport::Http => c.http_frames.increment(1),
                Transport::WebSocket => c.ws_frames.increment(1),
                Transport::Grpc => c.grpc_frames.increment(1),
            }
            if fault_score >= FAULT_ALARM_SCORE {
                c.alarms.increment(1);
            }
        }
    }

    pub fn rejected(&self, reason: &'static str) {
        let key = Key::from_parts("expectd_frames_rejected_total", vec![Label::new("reason", reason)]);
        self.recorder.register_counter(&key, &METADATA).increment(1);
    }

    /// A periodic snapshot written, or not.
    pub fn snapshot(&self, ok: bool) {
        if ok {
            self.snapshots_written.increment(1);
            let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64());
            self.snapshot_last_success.set(now);
        } else {
            self.snapshots_failed.increment(1);
        }
    }

    pub fn ws_message(&self, seconds: f64) {
        self.ws_message_seconds.record(seconds);
    }

    pub fn ws_connections(&self) -> &Gauge {
        &self.ws_connections
    }

    pub fn request(&self, route: &str, method: &str, status: u16, seconds: f64) {
        let labels = vec![
            Label::new("route", route.to_owned()),
            Label::new("method", method.to_owned()),
            Label::new("status", status.to_string()),
        ];
        let key = Key::from_parts("expectd_http_request_duration_seconds", labels);
        self.recorder.register_histogram(&key, &METADATA).record(seconds);
    }

    /// The connection counts of one listener (`data` or `admin`).
    pub fn connections(&self, listener: &'static str) -> Arc<Connections> {
        let labels = |extra: Option<(&'static str, &'static str)>| {
            let mut labels = vec![Label::new("listener", listener)];
            labels.extend(extra.map(|(k, v)| Label::new(k, v)));
            labels
        };
        let counter =
            |name: &'static str, labels: Vec<Label>| self.recorder.register_counter(&Key::from_parts(name, labels), &METADATA);
        Arc::new(Connections {
            open: self.recorder.register_gauge(&Key::from_parts("expectd_connections", labels(None)), &METADATA),
            refused: counter("expectd_connections_refused_total", labels(None)),
            closed: CLOSE_REASONS
                .iter()
                .map(|&reason| (reason, counter("expectd_connections_closed_total", labels(Some(("reason", reason))))))
                .collect(),
        })
    }

    /// The text exposition, with the store's and the step queue's figures read now.
    /// Folds the histograms' pending samples into their buckets. The recorder is built without
    /// the exporter's own upkeep task, and until a scrape it keeps every sample: without this,
    /// memory grows with every request on a server nobody scrapes (0.5 MB a minute in the soak).
    pub fn upkeep(&self) {
        self.handle.run_upkeep();
    }

    pub fn render(&self, streams: &Streams, queued: usize) -> String {
        self.step_queue.set(queued as f64);
        self.active_streams.set(streams.len() as f64);
        if let Some(store) = streams.memory() {
            self.evicted_idle.absolute(store.counters().evicted_idle.load(Ordering::Relaxed));
            self.evicted_capacity.absolute(store.counters().evicted_capacity.load(Ordering::Relaxed));
        }
        self.handle.render()
    }

    /// What the Redis backend reports: its round trips, lost compare-and-sets, errors by kind.
    pub fn state(&self) -> Arc<StateMetrics> {
        let errors = REDIS_ERRORS
            .iter()
            .map(|&kind| {
                let key = Key::from_parts("expectd_state_errors_total", vec![Label::new("kind", kind)]);
                (kind, self.recorder.register_counter(&key, &METADATA))
            })
            .collect();
        Arc::new(StateMetrics {
            round_trips: self.recorder.register_histogram(&Key::from_name("expectd_state_round_trip_seconds"), &METADATA),
            conflicts: self.recorder.register_counter(&Key::from_name("expectd_state_conflicts_total"), &METADATA),
            errors,
        })
    }
}

/// The kinds `stream::redis` names its errors by.
const REDIS_ERRORS: &[&str] = &["timeout", "refused", "io", "server", "corrupt", "other"];

pub struct StateMetrics {
    round_trips: Histogram,
    conflicts: Counter,
    errors: Vec<(&'static str, Counter)>,
}

impl Observer for StateMetrics {
    fn round_trip(&self, took: std::time::Duration) {
        self.round_trips.record(took.as_secs_f64());
    }

    fn conflict(&self) {
        self.conflicts.increment(1);
    }

    fn error(&self, kind: &'static str) {
        if let Some((_, counter)) = self.errors.iter().find(|(k, _)| *k == kind) {
            counter.increment(1);
        }
    }
}

/// Why the server closes a connection before its client does: the listener's timeouts and the
/// malformed requests hyper refuses by itself.
const CLOSE_REASONS: &[&str] =
    &["header_timeout", "idle_timeout", "send_timeout", "tls_handshake", "bad_request", "uri_too_long", "headers_too_large"];

/// One listener's connections: open now, refused at the cap, closed by the server and why.
pub struct Connections {
    open: Gauge,
    refused: Counter,
    closed: Vec<(&'static str, Counter)>,
}

impl Connections {
    /// Counts a connection as open until the returned guard drops.
    pub fn opened(&self) -> OpenConnection {
        self.open.increment(1);
        OpenConnection(self.open.clone())
    }

    pub fn refused(&self) {
        self.refused.increment(1);
    }

    pub fn closed(&self, reason: &str) {
        if let Some((_, counter)) = self.closed.iter().find(|(r, _)| *r == reason) {
            counter.increment(1);
        }
    }
}

pub struct OpenConnection(Gauge);

impl Drop for OpenConnection {
    fn drop(&mut self) {
        self.0.decrement(1);
    }
}
