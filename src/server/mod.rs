//! `expectd serve`: the models over HTTP and WebSocket, with per-stream state, health and
//! metrics. The only module that knows HTTP; the work is `stream::Store::submit`, which runs the
//! same `filter::step` as `expectd score` and `expectd filter`.
//!
//! `run(listener, config, shutdown)` takes its listener and shutdown signal as arguments, so
//! tests run the real server in-process on `127.0.0.1:0`.
//!
//! The modules, each using only those above it: `codec` (a frame body decoded, a reply
//! encoded), `wire` (the other JSON messages), `metrics`, `tls` (certificates, reloaded), `pool`
//! (the step threads and their bounded queue); `error` (the one `ApiError` → HTTP mapping);
//! `access` (Host, Origin, tokens and scopes, rate limits), `access_log` (what a log line says);
//! `app` (the state handlers share); `listen` (connections: the cap, TLS, timeouts); `frame`
//! (one frame, whichever transport), `extract` (checked path and query), `view`; `ws`, `oip`
//! (the Open Inference Protocol's REST routes and gRPC service) and `routes` (the transports).
//! This file only configures and runs them.

mod access;
mod access_log;
mod app;
pub mod codec;
mod error;
mod events;
mod extract;
mod frame;
mod listen;
mod metrics;
pub mod oip;
mod page;
mod pool;
mod routes;
pub mod tls;
mod view;
mod wire;
mod ws;

pub use error::{ApiError, RETRY_AFTER_SECONDS};
pub use metrics::FAULT_ALARM_SCORE;

use std::future::Future;
use std::io::IsTerminal;
use std::net::SocketAddr;
use std::num::NonZeroU32;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::{watch, Semaphore};
use tracing::{error, info, warn};

use self::app::{stopped, App};
use self::listen::{Listener, Timeouts};
use self::tls::{Tls, TlsError};
use crate::auth::TokenFileError;
use crate::builtin;
use crate::dataset::ImageLimits;
use crate::modelfile::ModelFileError;
use crate::stream::redis::{RedisConfig, RedisSetupError, RedisState};
use crate::stream::{check_writable, Catalog, OnInvalid, SnapshotError, StateLocation, Store, StoreConfig, Streams};

pub const DEFAULT_ADDR: &str = "127.0.0.1:8080";
pub const DEFAULT_MAX_STREAMS: usize = 100_000;
pub const DEFAULT_IDLE_TTL_SECONDS: u64 = 3600;
pub const DEFAULT_MAX_BODY: usize = 1 << 20;
pub const DEFAULT_MAX_INFLIGHT: usize = 1024;
pub const DEFAULT_MAX_CONNECTIONS: usize = 1024;
pub const DEFAULT_HEADER_TIMEOUT_SECONDS: f64 = 10.0;
pub const DEFAULT_BODY_TIMEOUT_SECONDS: f64 = 30.0;
pub const DEFAULT_IDLE_TIMEOUT_SECONDS: f64 = 60.0;
pub const DEFAULT_WS_IDLE_TIMEOUT_SECONDS: f64 = 120.0;
/// Connections the admin listener keeps (probes and a scraper need few).
pub const ADMIN_MAX_CONNECTIONS: usize = 32;
/// File descriptors kept back from the data listener's cap: the admin listener's, and room
/// for snapshots, model files, the runtime and the step threads.
const RESERVED_FDS: u64 = ADMIN_MAX_CONNECTIONS as u64 + 32;
/// How often the TLS files are checked for a change.
const TLS_CHECK_EVERY: Duration = Duration::from_secs(2);
pub const DEFAULT_SNAPSHOT_EVERY_SECONDS: u64 = 60;
pub const DEFAULT_SHUTDOWN_GRACE_SECONDS: u64 = 10;
/// Frames of one stream that may wait for it at once before more get 503.
pub const MAX_PENDING_PER_STREAM: usize = 64;
/// Events a watcher may fall behind (see `events`).
pub const DEFAULT_EVENT_BUFFER: usize = 256;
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
    /// Where streams live: `memory` (this process), or redis://[:PASSWORD@]HOST:PORT[/DB]
    /// (rediss:// for TLS), shared by every replica given the same URL: any replica serves any
    /// stream, and a frame is answered only once its state is in Redis.
    #[arg(long, env = "EXPECTD_STATE", default_value = "memory", conflicts_with = "snapshot")]
    pub state: StateLocation,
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
    /// Most frames waiting for a step thread; more get 503 with Retry-After at once (an
    /// `overloaded` error message on a WebSocket).
    #[arg(long, env = "EXPECTD_MAX_INFLIGHT", default_value_t = DEFAULT_MAX_INFLIGHT)]
    pub max_inflight: usize,
    /// Threads that decode and step frames (default: one per core; four per core with
    /// `--state redis://`, where each thread waits out its frame's round trip).
    #[arg(long, env = "EXPECTD_STEP_THREADS")]
    pub step_threads: Option<usize>,
    /// Token file: one `TOKEN SCOPES [PREFIX]` per line (scopes from read, write, admin,
    /// metrics). Read again on SIGHUP. Without it every client may do everything, so only a
    /// loopback --addr is served unless --insecure-no-auth.
    #[arg(long, env = "EXPECTD_AUTH_TOKENS")]
    pub auth_tokens: Option<PathBuf>,
    /// Serve a non-loopback --addr without --auth-tokens.
    #[arg(long, env = "EXPECTD_INSECURE_NO_AUTH")]
    pub insecure_no_auth: bool,
    /// PEM certificate chain: serve HTTPS and WSS (with --tls-key). Read again on SIGHUP and
    /// when the file changes.
    #[arg(long, env = "EXPECTD_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, env = "EXPECTD_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// A second, plain-HTTP listener for /healthz, /readyz and /metrics (no token needed), which
    /// answers however busy the data port is.
    #[arg(long, env = "EXPECTD_ADMIN_ADDR")]
    pub admin_addr: Option<SocketAddr>,
    /// A listener for the Open Inference Protocol's gRPC service (plain HTTP/2; the same tokens,
    /// scopes and limits as the HTTP routes). Not with --tls-cert, which it would bypass.
    #[arg(long, env = "EXPECTD_GRPC_ADDR", conflicts_with = "tls_cert")]
    pub grpc_addr: Option<SocketAddr>,
    /// Most open connections on --addr, WebSockets included, and as many again on --grpc-addr
    /// (kept below the open-files limit); more get 503 (gRPC: a GOAWAY).
    #[arg(long, env = "EXPECTD_MAX_CONNECTIONS", default_value_t = DEFAULT_MAX_CONNECTIONS)]
    pub max_connections: usize,
    /// Seconds a client has to send a request's headers.
    #[arg(long, env = "EXPECTD_HEADER_TIMEOUT", value_parser = seconds, default_value_t = DEFAULT_HEADER_TIMEOUT_SECONDS)]
    pub header_timeout: f64,
    /// Seconds a client has to send a frame's body.
    #[arg(long, env = "EXPECTD_BODY_TIMEOUT", value_parser = seconds, default_value_t = DEFAULT_BODY_TIMEOUT_SECONDS)]
    pub body_timeout: f64,
    /// Seconds a keep-alive connection may sit idle between requests (and a reply may wait for
    /// a client that reads nothing).
    #[arg(long, env = "EXPECTD_IDLE_TIMEOUT", value_parser = seconds, default_value_t = DEFAULT_IDLE_TIMEOUT_SECONDS)]
    pub idle_timeout: f64,
    /// Seconds a WebSocket may go without a message (pings count) before it is closed.
    #[arg(long, env = "EXPECTD_WS_IDLE_TIMEOUT", value_parser = seconds, default_value_t = DEFAULT_WS_IDLE_TIMEOUT_SECONDS)]
    pub ws_idle_timeout: f64,
    /// Browser origins allowed besides the server's own, comma-separated (`*`: any). Requests
    /// without an Origin header (curl, servers) are not affected.
    #[arg(long, env = "EXPECTD_ALLOWED_ORIGINS", value_delimiter = ',')]
    pub allowed_origins: Vec<String>,
    /// Host names served besides IP literals and localhost, comma-separated. Without tokens
    /// nothing else is served (DNS rebinding); with tokens, any Host unless this lists some.
    #[arg(long, env = "EXPECTD_ALLOWED_HOSTS", value_delimiter = ',')]
    pub allowed_hosts: Vec<String>,
    /// Frames per second each token (without tokens: each peer address) may send; more get
    /// 429 with Retry-After.
    #[arg(long, env = "EXPECTD_RATE_LIMIT")]
    pub rate_limit: Option<NonZeroU32>,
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

/// A non-negative number of seconds.
fn seconds(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(s) if s > 0.0 && s.is_finite() => Ok(s),
        _ => Err(format!("{text:?} is not a positive number of seconds")),
    }
}

/// What `run` needs; `ServeArgs` without the process-level parts (address, logging, threads).
#[derive(Clone, Debug)]
pub struct ServerConfig {
    pub state: StateLocation,
    pub models_dir: Option<PathBuf>,
    pub snapshot: Option<PathBuf>,
    /// `None`: only on shutdown.
    pub snapshot_every: Option<Duration>,
    pub snapshot_recover: SnapshotRecover,
    pub store: StoreConfig,
    pub max_body: usize,
    pub max_inflight: usize,
    pub step_threads: usize,
    pub image_limits: ImageLimits,
    /// Image frames decoded at once.
    pub image_decodes: usize,
    pub shutdown_grace: Duration,
    pub auth_tokens: Option<PathBuf>,
    pub insecure_no_auth: bool,
    /// Certificate chain and key files.
    pub tls: Option<(PathBuf, PathBuf)>,
    pub admin_addr: Option<SocketAddr>,
    /// The Open Inference Protocol's gRPC listener.
    pub grpc_addr: Option<SocketAddr>,
    pub max_connections: usize,
    pub header_timeout: Duration,
    pub body_timeout: Duration,
    pub idle_timeout: Duration,
    pub ws_idle_timeout: Duration,
    pub allowed_origins: Vec<String>,
    pub allowed_hosts: Vec<String>,
    pub rate_limit: Option<NonZeroU32>,
    /// Events a page watching a stream may fall behind before it skips ahead (and is told).
    pub event_buffer: usize,
}

/// A Redis-backed step thread blocks on its frame's round trip, so more threads than cores
/// keep the cores busy (BENCHMARKS.md, Replicas sharing Redis).
const REDIS_THREADS_PER_CORE: usize = 4;

fn cores() -> usize {
    std::thread::available_parallelism().map_or(2, |n| n.get())
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            state: StateLocation::Memory,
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
            step_threads: cores(),
            image_limits: ImageLimits::SERVER,
            image_decodes: cores(),
            shutdown_grace: Duration::from_secs(DEFAULT_SHUTDOWN_GRACE_SECONDS),
            auth_tokens: None,
            insecure_no_auth: false,
            tls: None,
            admin_addr: None,
            grpc_addr: None,
            max_connections: DEFAULT_MAX_CONNECTIONS,
            header_timeout: Duration::from_secs_f64(DEFAULT_HEADER_TIMEOUT_SECONDS),
            body_timeout: Duration::from_secs_f64(DEFAULT_BODY_TIMEOUT_SECONDS),
            idle_timeout: Duration::from_secs_f64(DEFAULT_IDLE_TIMEOUT_SECONDS),
            ws_idle_timeout: Duration::from_secs_f64(DEFAULT_WS_IDLE_TIMEOUT_SECONDS),
            allowed_origins: Vec::new(),
            allowed_hosts: Vec::new(),
            rate_limit: None,
            event_buffer: DEFAULT_EVENT_BUFFER,
        }
    }
}

impl From<&ServeArgs> for ServerConfig {
    fn from(a: &ServeArgs) -> Self {
        let defaults = ServerConfig::default();
        ServerConfig {
            state: a.state.clone(),
            models_dir: a.models.clone(),
            snapshot: a.snapshot.clone(),
            snapshot_every: (a.snapshot_every > 0).then(|| Duration::from_secs(a.snapshot_every)),
            snapshot_recover: a.snapshot_recover,
            store: StoreConfig { max_streams: a.max_streams, idle_ttl: Duration::from_secs(a.idle_ttl), ..defaults.store },
            max_body: a.max_body,
            max_inflight: a.max_inflight,
            step_threads: a.step_threads.filter(|&n| n > 0).unwrap_or(match a.state {
                StateLocation::Memory => defaults.step_threads,
                // Measured on 2 cores, one replica, sticky: 2 threads 5 100 frames/s, 8 threads 11 250.
                StateLocation::Redis(_) => defaults.step_threads * REDIS_THREADS_PER_CORE,
            }),
            image_limits: ImageLimits { max_pixels: a.max_image_pixels },
            image_decodes: a.image_decodes.unwrap_or(defaults.image_decodes),
            shutdown_grace: Duration::from_secs(a.shutdown_grace),
            auth_tokens: a.auth_tokens.clone(),
            insecure_no_auth: a.insecure_no_auth,
            tls: a.tls_cert.clone().zip(a.tls_key.clone()),
            admin_addr: a.admin_addr,
            grpc_addr: a.grpc_addr,
            max_connections: a.max_connections,
            header_timeout: Duration::from_secs_f64(a.header_timeout),
            body_timeout: Duration::from_secs_f64(a.body_timeout),
            idle_timeout: Duration::from_secs_f64(a.idle_timeout),
            ws_idle_timeout: Duration::from_secs_f64(a.ws_idle_timeout),
            allowed_origins: a.allowed_origins.clone(),
            allowed_hosts: a.allowed_hosts.clone(),
            rate_limit: a.rate_limit,
            event_buffer: defaults.event_buffer,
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
    #[error(
        "--max-streams, --max-body, --max-inflight, --max-connections, --max-image-pixels and --image-decodes must be at least 1"
    )]
    Config,
    #[error(transparent)]
    Tokens(#[from] TokenFileError),
    #[error("TLS: {0}")]
    Tls(#[from] TlsError),
    #[error(
        "refusing to serve {0} without --auth-tokens: anyone who reaches it could read and delete every stream \
         (give a token file, listen on a loopback address, or pass --insecure-no-auth)"
    )]
    OpenToNetwork(SocketAddr),
    #[error("--admin-addr {0} is the data address")]
    AdminIsData(SocketAddr),
    #[error("--grpc-addr serves plain HTTP/2, which would bypass --tls-cert; terminate TLS in front of it instead")]
    GrpcWithTls,
    #[error(transparent)]
    Redis(#[from] RedisSetupError),
    #[error("--snapshot is for --state memory; Redis keeps the streams of --state redis://")]
    SnapshotWithRedis,
}

/// The connection cap of each of `listeners` capped listeners (the data listener, and the gRPC
/// listener when there is one): `wanted`, or less if the open-files limit (raised to its hard
/// maximum first) would not leave room for all of them and everything else.
fn connection_cap(wanted: usize, listeners: u64) -> usize {
    use rustix::process::{getrlimit, setrlimit, Resource};
    let mut limit = getrlimit(Resource::Nofile);
    if limit.current < limit.maximum {
        limit.current = limit.maximum;
        // Not allowed everywhere; the limit as it was is then what there is.
        let _ = setrlimit(Resource::Nofile, limit);
        limit = getrlimit(Resource::Nofile);
    }
    let Some(files) = limit.current else { return wanted };
    let room = (files.saturating_sub(RESERVED_FDS) / listeners.max(1)).max(1);
    if (wanted as u64) > room {
        warn!(
            max_connections = wanted,
            open_files_limit = files,
            serving = room,
            "The open-files limit lowers --max-connections."
        );
        return room as usize;
    }
    wanted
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
        || config.max_connections == 0
        || config.image_limits.max_pixels == 0
        || config.image_decodes == 0
    {
        return Err(ServerError::Config);
    }
    let addr = listener.local_addr().map_err(|source| ServerError::Io { what: "listener".into(), source })?;
    let access = Arc::new(access::Access::new(
        config.auth_tokens.clone(),
        &config.allowed_origins,
        &config.allowed_hosts,
        config.rate_limit,
    )?);
    if !access.tokens().required() && !config.insecure_no_auth {
        if let Some(open) = [Some(addr), config.grpc_addr].into_iter().flatten().find(|a| !a.ip().is_loopback()) {
            return Err(ServerError::OpenToNetwork(open));
        }
    }
    if config.grpc_addr.is_some() && config.tls.is_some() {
        return Err(ServerError::GrpcWithTls);
    }
    let tls = config.tls.as_ref().map(|(cert, key)| Tls::load(cert, key)).transpose()?.map(Arc::new);
    let admin = match config.admin_addr {
        Some(a) if a == addr => return Err(ServerError::AdminIsData(a)),
        Some(a) => Some(bind(a).await?),
        None => None,
    };
    let grpc = match config.grpc_addr {
        Some(a) => Some(bind(a).await?),
        None => None,
    };
    let catalog = Catalog::new(builtin::models(config.models_dir.as_deref())?)?;
    let store = Store::new(config.store);
    if let Some(path) = &config.snapshot {
        restore(&store, path, &catalog, config.snapshot_recover)?;
    }
    let metrics = metrics::Metrics::new(&catalog).map_err(ServerError::Metrics)?;
    let streams = match &config.state {
        StateLocation::Memory => Streams::Memory(store.clone()),
        StateLocation::Redis(_) if config.snapshot.is_some() => return Err(ServerError::SnapshotWithRedis),
        StateLocation::Redis(url) => {
            let redis = RedisConfig { url: url.clone(), idle_ttl: config.store.idle_ttl, max_cached: config.store.max_streams };
            Streams::Redis(RedisState::new(redis, metrics.state())?)
        }
    };
    let events = events::Events::new(config.event_buffer);
    let evicted = events.clone();
    store.on_evict(move |id, why| evicted.removed(id, events::Removal::Evicted(why)));
    let (stop, stopping) = watch::channel(false);
    let pool = pool::StepPool::new(config.step_threads, config.max_inflight)
        .map_err(|source| ServerError::Io { what: "step threads".into(), source })?;
    let timeouts = Timeouts { header: config.header_timeout, idle: config.idle_timeout };
    let max_connections = connection_cap(config.max_connections, 1 + u64::from(grpc.is_some()));
    let data = Listener { tcp: listener, tls: tls.clone(), max_connections, timeouts, metrics: metrics.connections("data") };
    let grpc = grpc.map(|tcp| Listener { tcp, tls: None, max_connections, timeouts, metrics: metrics.connections("grpc") });
    let admin = admin.map(|tcp| Listener {
        tcp,
        tls: None,
        max_connections: ADMIN_MAX_CONNECTIONS,
        timeouts,
        metrics: metrics.connections("admin"),
    });
    let app = Arc::new(App {
        catalog,
        store: streams,
        metrics,
        events,
        access,
        pool,
        log_throttle: access_log::Throttle::default(),
        max_body: config.max_body,
        body_timeout: config.body_timeout,
        ws_idle_timeout: config.ws_idle_timeout,
        image_limits: config.image_limits,
        decodes: Arc::new(Semaphore::new(config.image_decodes)),
        snapshot_failures: AtomicU32::new(0),
        shutdown: stopping.clone(),
    });
    let admin_addr = admin.as_ref().and_then(|a| a.tcp.local_addr().ok());
    let grpc_addr = grpc.as_ref().and_then(|g| g.tcp.local_addr().ok());
    info!(
        %addr,
        admin = admin_addr.map(|a| a.to_string()).unwrap_or_default(),
        grpc = grpc_addr.map(|a| a.to_string()).unwrap_or_default(),
        tls = tls.is_some(),
        state = %config.state,
        tokens = app.access.tokens().required(),
        max_connections = data.max_connections,
        models = app.catalog.len(),
        "Serving."
    );

    let sweeper = tokio::spawn(sweep_every(app.clone(), sweep_interval(config.store.idle_ttl), stopping.clone()));
    let snapshotter = match (&config.snapshot, config.snapshot_every) {
        (Some(path), Some(every)) => Some(tokio::spawn(snapshot_every(app.clone(), path.clone(), every, stopping.clone()))),
        _ => None,
    };
    let flusher = tokio::spawn(events::flush_every(app.clone(), stopping.clone()));
    let reloader = tokio::spawn(reload_on_change(app.clone(), tls, stopping.clone()));
    let admin_server = admin.map(|admin| tokio::spawn(listen::serve(admin, routes::admin_router(app.clone()), stopping.clone())));
    let grpc_server = grpc.map(|grpc| {
        let (oip, stopping) = (Arc::new(oip::Oip::new(app.clone())), stopping.clone());
        tokio::spawn(async move {
            if let Err(e) = oip::serve_grpc(grpc, oip, stopping).await {
                error!(error = %e, "The gRPC listener failed.");
            }
        })
    });
    let server = listen::serve(data, routes::router(app), stopping.clone());
    tokio::pin!(server);
    tokio::select! {
        () = &mut server => {}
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
    flusher.abort();
    reloader.abort();
    if let Some(task) = admin_server {
        task.abort();
    }
    if let Some(task) = grpc_server {
        // Its streams ended with the shutdown signal; a client that keeps its connection open
        // does not hold the process.
        if tokio::time::timeout(config.shutdown_grace, task).await.is_err() {
            warn!("gRPC connections did not close in time.");
        }
    }
    if let Some(task) = snapshotter {
        task.abort();
    }
    if let Some(path) = config.snapshot {
        let written = write_snapshot(store, path.clone()).await?;
        info!(path = %path.display(), streams = written, "Snapshot written.");
    }
    Ok(())
}

async fn bind(addr: SocketAddr) -> Result<TcpListener, ServerError> {
    TcpListener::bind(addr).await.map_err(|source| ServerError::Io { what: format!("binding {addr}"), source })
}

/// SIGHUP reads the token file and the TLS files again; the TLS files are also read when they
/// change. A file that fails to load leaves what is in force as it was.
async fn reload_on_change(app: Arc<App>, tls: Option<Arc<Tls>>, stopping: watch::Receiver<bool>) {
    #[cfg(unix)]
    let mut hangup = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup()).ok();
    let mut tick = tokio::time::interval(TLS_CHECK_EVERY);
    loop {
        #[cfg(unix)]
        let hung_up = async {
            match hangup.as_mut() {
                Some(h) => h.recv().await,
                None => std::future::pending().await,
            }
        };
        #[cfg(not(unix))]
        let hung_up = std::future::pending::<Option<()>>();
        let signalled = tokio::select! {
            _ = hung_up => true,
            _ = tick.tick() => false,
            _ = stopped(stopping.clone()) => return,
        };
        if signalled {
            match app.access.reload_tokens() {
                Ok(true) => info!(tokens = app.access.tokens().required(), "Token file reloaded."),
                Ok(false) => {}
                Err(e) => error!(error = %e, "Token file not reloaded; the previous tokens stay in force."),
            }
        }
        if let Some(tls) = &tls {
            let reloaded = if signalled { tls.reload().map(|()| true) } else { tls.reload_if_changed() };
            match reloaded {
                Ok(true) => info!("TLS certificate reloaded."),
                Ok(false) => {}
                Err(e) => error!(error = %e, "TLS certificate not reloaded; the previous one is still served."),
            }
        }
    }
}

fn sweep_interval(idle_ttl: Duration) -> Duration {
    (idle_ttl / 4).clamp(Duration::from_millis(50), Duration::from_secs(5))
}

async fn sweep_every(app: Arc<App>, every: Duration, stopping: watch::Receiver<bool>) {
    let mut tick = tokio::time::interval(every);
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = stopped(stopping.clone()) => return,
        }
        app.access.forget_idle_clients();
        app.metrics.upkeep();
        let Some(swept) = app.store.memory().cloned() else { continue };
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
    // Snapshots are of the in-memory store only (`--snapshot` conflicts with `--state redis://`).
    let Some(store) = app.store.memory().cloned() else { return };
    let mut tick = tokio::time::interval(every);
    tick.tick().await;
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = stopped(stopping.clone()) => return,
        }
        let written = write_snapshot(store.clone(), path.clone()).await;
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

/// Without `RUST_LOG`: expectd's own lines from INFO, its dependencies' (hyper, tungstenite,
/// rustls, ...) only from WARN.
pub const DEFAULT_LOG_FILTER: &str = "warn,expectd=info";

pub fn init_tracing(format: LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(DEFAULT_LOG_FILTER));
    // Colour codes only for a person at a terminal, never into a file or a pipe.
    let builder =
        tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_ansi(std::io::stderr().is_terminal());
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
