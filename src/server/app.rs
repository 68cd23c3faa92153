//! What every handler shares: the models, the streams, the metrics, who may do what, the step
//! pool and the limits. Built once by `run`; the handlers only read it (the store, metrics and
//! token table lock inside).

use std::sync::atomic::AtomicU32;
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::{watch, Semaphore};

use super::access::Access;
use super::error::ApiError;
use super::events::Events;
use super::metrics::Metrics;
use super::pool::StepPool;
use crate::dataset::ImageLimits;
use crate::stream::{Catalog, Streams};

pub struct App {
    pub catalog: Catalog,
    pub store: Streams,
    pub metrics: Metrics,
    /// What pages watching the streams are sent.
    pub events: Events,
    pub access: Arc<Access>,
    /// Where frames are decoded and stepped: HTTP and WebSocket frames share its bounded queue
    /// (`--max-inflight`), and one that finds it full is `overloaded` at once.
    pub pool: StepPool,
    /// Keeps shed-request log lines to one a second.
    pub log_throttle: super::access_log::Throttle,
    pub max_body: usize,
    pub body_timeout: Duration,
    pub ws_idle_timeout: Duration,
    pub image_limits: ImageLimits,
    /// Turns at decoding an image: each decode holds up to its pixel budget in memory.
    pub decodes: Arc<Semaphore>,
    /// Periodic snapshots that have failed since the last that succeeded.
    pub snapshot_failures: AtomicU32,
    /// Becomes `true` when shutdown begins.
    pub shutdown: watch::Receiver<bool>,
}

impl App {
    /// Whether the server serves frames now (`/readyz`, and the Open Inference Protocol's
    /// readiness): not shutting down, models loaded, the stream store reachable, snapshots not
    /// failing.
    pub async fn ready(&self) -> Result<(), ApiError> {
        if *self.shutdown.borrow() {
            return Err(ApiError::NotReady("shutting down"));
        }
        if self.catalog.is_empty() {
            return Err(ApiError::NotReady("no models loaded"));
        }
        if !self.store.reachable().await {
            return Err(ApiError::NotReady("stream store unreachable"));
        }
        if self.snapshot_failures.load(std::sync::atomic::Ordering::Relaxed) >= super::SNAPSHOT_FAILURES_NOT_READY {
            return Err(ApiError::NotReady("snapshots are failing"));
        }
        Ok(())
    }
}

/// Resolves once shutdown has begun.
pub async fn stopped(mut stopping: watch::Receiver<bool>) {
    let _ = stopping.wait_for(|s| *s).await;
}
