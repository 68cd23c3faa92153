//! `expectd serve`: the models over HTTP and WebSocket, with per-stream state, health and
//! metrics. The only module that knows HTTP; the work is `stream::Store::submit`, which runs the
//! same `filter::step` as `expectd score` and `expectd filter`.
//!
//! `run(listener, config, shutdown)` takes its listener and shutdown signal as arguments, so
//! tests run the real server in-process on `127.0.0.1:0`.
//!
//! The modules, each using only those above it: `codec` (a frame body decoded, a reply
//! encoded), `wire` (the other JSON messages), `metrics`; `error` (the one `ApiError` → HTTP
//! mapping); `app` (the state handlers share); `frame` (one frame, whichever transport), `extract`
//! (checked path and query), `view`; `ws` and `routes` (the transports). This file only
//! configures and runs them.

mod app;
pub mod codec;
mod error;
mod extract;
mod frame;
mod metrics;
mod routes;
mod view;
mod wire;
mod ws;

pub use error::{ApiError, RETRY_AFTER_SECONDS};
pub use metrics::FAULT_ALARM_SCORE;

use std::future::{Future, IntoFuture};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::{watch, Semaphore};
use tracing::{error, info, warn};

use crate::builtin;
use crate::dataset::ImageLimits;
use crate::modelfile::ModelFileError;
use crate::stream::{check_writable, Catalog, OnInvalid, SnapshotError, Store, StoreConfig};
use app::{stopped, App};

pub const DEFAULT_ADDR: &str = "127.0.0.1:8080";
pub const DEFAULT_MAX_STREAMS: usize = 100_000;
pub const DEFAULT_IDLE_TTL_SECONDS: u64 = 3600;
pub const DEFAULT_MAX_BODY: usize = 1 << 20;
pub const DEFAULT_MAX_INFLIGHT: usize = 1024;
pub const DEFAULT_SNAPSHOT_EVERY_SECONDS: u64 = 60;
pub const DEFAULT_SHUTDOWN_GRACE_SECONDS: u64 = 10;
/// Frames of one stream that may wait for it at once before more get 503.
pub const MAX_PENDING_PER_STREAM: usize = 64;
/// Periodic snapshots that fail this many times in a row make `/readyz` fail until one succeeds.
pub const SNAPSHOT_FAILURES_NOT_READY: u32 = 3;
/// An active stream keeps its next state cached; one idle this long drops it (see `stream`).
/// Short, because the cost of compacting an active stream is one extra step per sweep.
pub const COMPACT_AFTER: Duration = Duration::from_secs(10);

/// What to do on start when no generation of the snapshot is valid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SnapshotRecover {
    /// Refuse to start, naming each file and what is wrong with it.
    Refuse,
    /// Move the invalid files aside (`NAME.corrupt-UNIXTIME`) and start with no streams.
    Empty,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    Human,
    Json,
}

/// Every flag is also an `EXPECTD_*` environment variable.
#[derive(Clone, Debug, clap::Args)]
pub struct ServeArgs {
    /// Address to listen on.
    #[arg(long, env = "EXPECTD_ADDR", default_value = DEFAULT_ADDR)]
    pub addr: SocketAddr,
    /// A folder of extra or replacement `*.model` files (a model replaces the built-in one of
    /// the same name).
    #[arg(long, env = "EXPECTD_MODELS")]
    pub models: Option<PathBuf>,
    /// State file: loaded on start if present, written on shutdown and every --snapshot-every.
    /// The generation before the newest is kept as PATH.prev and loaded when the newest is
    /// corrupt; its folder must exist.
    #[arg(long, env = "EXPECTD_SNAPSHOT")]
    pub snapshot: Option<PathBuf>,
    /// On start, when neither generation of the snapshot is valid.
    #[arg(long, env = "EXPECTD_SNAPSHOT_RECOVER", value_enum, default_value_t = SnapshotRecover::Refuse)]
    pub snapshot_recover: SnapshotRecover,
    /// Seconds between snapshots while running (0: only on shutdown).
    #[arg(long, env = "EXPECTD_SNAPSHOT_EVERY", default_value_t = DEFAULT_SNAPSHOT_EVERY_SECONDS)]
    pub snapshot_every: u64,
    /// Most streams held; the least recently used is evicted past this.
    #[arg(long, env = "EXPECTD_MAX_STREAMS", default_value_t = DEFAULT_MAX_STREAMS)]
    pub max_streams: usize,
    /// Seconds after which an idle stream is forgotten.
    #[arg(long, env = "EXPECTD_IDLE_TTL", default_value_t = DEFAULT_IDLE_TTL_SECONDS)]
    pub idle_ttl: u64,
    /// Largest request body or WebSocket message, in bytes.
    #[arg(long, env = "EXPECTD_MAX_BODY", default_value_t = DEFAULT_MAX_BODY)]
    pub max_body: usize,
    /// Most frames processed at once; more get 503 with Retry-After (an `overloaded` error
    /// message on a WebSocket).
    #[arg(long, env = "EXPECTD_MAX_INFLIGHT", default_value_t = DEFAULT_MAX_INFLIGHT)]
    pub max_inflight: usize,
    /// Largest image frame, in pixels (width × height), checked from its header before it is
    /// decoded; larger ones get 413 image_too_large.
    #[arg(long, env = "EXPECTD_MAX_IMAGE_PIXELS", default_value_t = ImageLimits::SERVER.max_pixels)]
    pub max_image_pixels: u64,
    /// Most image frames decoded at once (default: one per core); more wait for a turn.
    #[arg(long, env = "EXPECTD_IMAGE_DECODES")]
    pub image_decodes: Option<usize>,
    /// Seconds in-flight requests get to finish on SIGTERM/SIGINT.
    #[arg(long, env = "EXPECTD_SHUTDOWN_GRACE", default_value_t = DEFAULT_SHUTDOWN_GRACE_SECONDS)]
    pub shutdown_grace: u64,
    /// Worker threads (default: one per core).
    #[arg(long, env = "EXPECTD_WORKERS")]
    pub workers: Option<usize>,
    #[arg(long, env = "EXPECTD_LOG_FORMAT", value_enum, default_value_t = LogFormat::Human)]
    pub log_format: LogFormat,
}

/// What `run` needs; `ServeArgs` without the process-level parts (address, logging, threads).
#[derive(Clone, Debug)]
pub struct ServerConfig {
    pub models_dir: Option<PathBuf>,
    pub snapshot: Option<PathBuf>,
    /// `None`: only on shutdown.
    pub snapshot_every: Option<Duration>,
    pub snapshot_recover: SnapshotRecover,
    pub store: StoreConfig,
    pub max_body: usize,
    pub max_inflight: usize,
    pub image_limits: ImageLimits,
    /// Image frames decoded at once.
    pub image_decodes: usize,
    pub shutdown_grace: Duration,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            models_dir: None,
            snapshot: None,
            snapshot_every: Some(Duration::from_secs(DEFAULT_SNAPSHOT_EVERY_SECONDS)),
            snapshot_recover: SnapshotRecover::Refuse,
            store: StoreConfig {
                max_streams: DEFAULT_MAX_STREAMS,
                idle_ttl: Duration::from_secs(DEFAULT_IDLE_TTL_SECONDS),
                compact_after: COMPACT_AFTER,
                max_pending: MAX_PENDING_PER_STREAM,
            },
            max_body: DEFAULT_MAX_BODY,
            max_inflight: DEFAULT_MAX_INFLIGHT,
            image_limits: ImageLimits::SERVER,
            image_decodes: std::thread::available_parallelism().map_or(1, usize::from),
            shutdown_grace: Duration::from_secs(DEFAULT_SHUTDOWN_GRACE_SECONDS),
        }
    }
}

impl From<&ServeArgs> for ServerConfig {
    fn from(a: &ServeArgs) -> Self {
        let defaults = ServerConfig::default();
        ServerConfig {
            models_dir: a.models.clone(),
            snapshot: a.snapshot.clone(),
            snapshot_every: (a.snapshot_every > 0).then(|| Duration::from_secs(a.snapshot_every)),
            snapshot_recover: a.snapshot_recover,
            store: StoreConfig { max_streams: a.max_streams, idle_ttl: Duration::from_secs(a.idle_ttl), ..defaults.store },
            max_body: a.max_body,
            max_inflight: a.max_inflight,
            image_limits: ImageLimits { max_pixels: a.max_image_pixels },
            image_decodes: a.image_decodes.unwrap_or(defaults.image_decodes),
            shutdown_grace: Duration::from_secs(a.shutdown_grace),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    #[error("loading models: {0}")]
    Models(#[from] ModelFileError),
    #[error(transparent)]
    Snapshot(#[from] SnapshotError),
    #[error("{0}; --snapshot-recover empty moves them aside and starts with no streams")]
    NoValidSnapshot(SnapshotError),
    #[error("metrics: {0}")]
    Metrics(String),
    #[error("{what}: {source}")]
    Io { what: String, source: std::io::Error },
    #[error("--max-streams, --max-body, --max-inflight, --max-image-pixels and --image-decodes must be at least 1")]
    Config,
}

/// Serves on `listener` until `shutdown` resolves, then lets in-flight requests finish (up to
/// the grace period), closes WebSockets and writes the snapshot.
pub async fn run(
    listener: TcpListener,
    config: ServerConfig,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<(), ServerError> {
    if config.store.max_streams == 0
        || config.max_body == 0
        || config.max_inflight == 0
        || config.image_limits.max_pixels == 0
        || config.image_decodes == 0
    {
        return Err(ServerError::Config);
    }
    let catalog = Catalog::new(builtin::models(config.models_dir.as_deref())?)?;
    let store = Store::new(config.store);
    if let Some(path) = &config.snapshot {
        restore(&store, path, &catalog, config.snapshot_recover)?;
    }
    let metrics = metrics::Metrics::new(&catalog).map_err(ServerError::Metrics)?;
    let (stop, stopping) = watch::channel(false);
    let app = Arc::new(App {
        catalog,
        store: store.clone(),
        metrics,
        max_body: config.max_body,
        inflight: Semaphore::new(config.max_inflight),
        image_limits: config.image_limits,
        decodes: Arc::new(Semaphore::new(config.image_decodes)),
        snapshot_failures: AtomicU32::new(0),
        shutdown: stopping.clone(),
    });
    let addr = listener.local_addr().map_err(|source| ServerError::Io { what: "listener".into(), source })?;
    info!(%addr, models = app.catalog.len(), "Serving.");

    let sweeper = tokio::spawn(sweep_every(store.clone(), sweep_interval(config.store.idle_ttl), stopping.clone()));
    let snapshotter = match (&config.snapshot, config.snapshot_every) {
        (Some(path), Some(every)) => Some(tokio::spawn(snapshot_every(app.clone(), path.clone(), every, stopping.clone()))),
        _ => None,
    };

    let server =
        axum::serve(listener, routes::router(app.clone())).with_graceful_shutdown(stopped(stopping.clone())).into_future();
    tokio::pin!(server);
    tokio::select! {
        result = &mut server => {
            result.map_err(|source| ServerError::Io { what: "serving".into(), source })?;
        }
        _ = shutdown => {
            info!("Shutting down.");
            let _ = stop.send(true);
            if tokio::time::timeout(config.shutdown_grace, &mut server).await.is_err() {
                warn!(grace_seconds = config.shutdown_grace.as_secs(), "In-flight requests did not finish in time.");
            }
        }
    }
    let _ = stop.send(true);
    sweeper.abort();
    if let Some(task) = snapshotter {
        task.abort();
    }
    if let Some(path) = config.snapshot {
        let written = write_snapshot(store, path.clone()).await?;
        info!(path = %path.display(), streams = written, "Snapshot written.");
    }
    Ok(())
}

fn sweep_interval(idle_ttl: Duration) -> Duration {
    (idle_ttl / 4).clamp(Duration::from_millis(50), Duration::from_secs(5))
}

async fn sweep_every(store: Store, every: Duration, stopping: watch::Receiver<bool>) {
    let mut tick = tokio::time::interval(every);
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = stopped(stopping.clone()) => return,
        }
        let swept = store.clone();
        if let Ok(forgotten) = tokio::task::spawn_blocking(move || swept.sweep()).await {
            if forgotten > 0 {
                info!(forgotten, "Idle streams forgotten.");
            }
        }
    }
}

/// Loads the newest valid generation of the snapshot at `path`, after checking that snapshots
/// can be written there.
fn restore(store: &Store, path: &std::path::Path, catalog: &Catalog, recover: SnapshotRecover) -> Result<(), ServerError> {
    check_writable(path)?;
    let on_invalid = match recover {
        SnapshotRecover::Refuse => OnInvalid::Refuse,
        SnapshotRecover::Empty => OnInvalid::StartEmpty,
    };
    let restored = store.restore_snapshot(path, catalog, on_invalid).map_err(|e| match e {
        SnapshotError::NoValidGeneration(_) => ServerError::NoValidSnapshot(e),
        e => ServerError::Snapshot(e),
    })?;
    for aside in &restored.set_aside {
        warn!(error = %aside.error, moved_to = %aside.to.display(), "Invalid snapshot moved aside.");
    }
    match &restored.loaded {
        Some((from, load)) => {
            info!(path = %from.display(), restored = load.restored, dropped = load.dropped, "Snapshot loaded.")
        }
        None if !restored.set_aside.is_empty() => warn!(path = %path.display(), "Starting with no streams."),
        None => {}
    }
    Ok(())
}

async fn snapshot_every(app: Arc<App>, path: PathBuf, every: Duration, stopping: watch::Receiver<bool>) {
    let mut tick = tokio::time::interval(every);
    tick.tick().await;
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = stopped(stopping.clone()) => return,
        }
        let written = write_snapshot(app.store.clone(), path.clone()).await;
        app.metrics.snapshot(written.is_ok());
        match written {
            Ok(_) => app.snapshot_failures.store(0, Ordering::Relaxed),
            Err(e) => {
                let in_a_row = app.snapshot_failures.fetch_add(1, Ordering::Relaxed) + 1;
                error!(error = %e, in_a_row, "Snapshot failed.");
            }
        }
    }
}

async fn write_snapshot(store: Store, path: PathBuf) -> Result<usize, ServerError> {
    tokio::task::spawn_blocking(move || store.save_snapshot(&path))
        .await
        .map_err(|e| ServerError::Io { what: "snapshot task".into(), source: std::io::Error::other(e) })?
        .map_err(ServerError::from)
}

/// Resolves on SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    let interrupt = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut terminate) => {
                tokio::select! {
                    _ = interrupt => {}
                    _ = terminate.recv() => {}
                }
            }
            Err(_) => {
                let _ = interrupt.await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = interrupt.await;
    }
}

fn init_tracing(format: LogFormat) {
    let filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr);
    let _ = match format {
        LogFormat::Human => builder.try_init(),
        LogFormat::Json => builder.json().try_init(),
    };
}

/// `expectd serve`.
pub fn serve(args: &ServeArgs) -> Result<(), ServerError> {
    init_tracing(args.log_format);
    let mut runtime = tokio::runtime::Builder::new_multi_thread();
    if let Some(workers) = args.workers.filter(|&w| w > 0) {
        runtime.worker_threads(workers);
    }
    let runtime = runtime.enable_all().build().map_err(|source| ServerError::Io { what: "runtime".into(), source })?;
    runtime.block_on(async {
        let listener = TcpListener::bind(args.addr)
            .await
            .map_err(|source| ServerError::Io { what: format!("binding {}", args.addr), source })?;
        run(listener, ServerConfig::from(args), shutdown_signal()).await
    })
}
