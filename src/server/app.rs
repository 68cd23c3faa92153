//! What every handler shares: the models, the streams, the metrics and the limits. Built once
//! by `run`; the handlers only read it (the store and metrics lock inside).

use tokio::sync::{watch, Semaphore, SemaphorePermit};

use super::error::ApiError;
use super::metrics::Metrics;
use crate::stream::{Catalog, Store};

pub struct App {
    pub catalog: Catalog,
    pub store: Store,
    pub metrics: Metrics,
    pub max_body: usize,
    pub inflight: Semaphore,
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
