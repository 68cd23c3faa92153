//! What every handler shares: the models, the streams, the metrics and the limits. Built once
//! by `run`; the handlers only read it (the store and metrics lock inside).

use std::sync::atomic::AtomicU32;
use std::sync::Arc;

use tokio::sync::{watch, Semaphore, SemaphorePermit};

use super::error::ApiError;
use super::metrics::Metrics;
use crate::dataset::ImageLimits;
use crate::stream::{Catalog, Store};

pub struct App {
    pub catalog: Catalog,
    pub store: Store,
    pub metrics: Metrics,
    pub max_body: usize,
    pub inflight: Semaphore,
    pub image_limits: ImageLimits,
    /// Turns at decoding an image: each decode holds up to its pixel budget in memory.
    pub decodes: Arc<Semaphore>,
    /// Periodic snapshots that have failed since the last that succeeded.
    pub snapshot_failures: AtomicU32,
    /// Becomes `true` when shutdown begins.
    pub shutdown: watch::Receiver<bool>,
}

impl App {
    /// A place among the frames processed at once, or `overloaded`: HTTP and WebSocket frames
    /// share the bound.
    pub fn admit(&self) -> Result<SemaphorePermit<'_>, ApiError> {
        self.inflight.try_acquire().map_err(|_| ApiError::Overloaded)
    }
}

/// Resolves once shutdown has begun.
pub async fn stopped(mut stopping: watch::Receiver<bool>) {
    let _ = stopping.wait_for(|s| *s).await;
}
