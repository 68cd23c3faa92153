//! `expectd state export` and `expectd state import`: every stream between Redis and a snapshot
//! file (the format `serve --snapshot` writes and loads), so that a single server can move to
//! replicas sharing Redis, and back, without losing a stream.

use std::path::PathBuf;
use std::sync::Arc;

use tracing::info;

use crate::builtin;
use crate::modelfile::ModelFileError;
use crate::stream::redis::{RedisConfig, RedisSetupError, RedisState, Unobserved};
use crate::stream::{Catalog, SnapshotError, StateLocation, Store, StoreConfig, StreamError};

#[derive(Debug, clap::Subcommand)]
pub enum StateCommand {
    /// Write every stream in Redis to a snapshot file (streams of models not served here are left out).
    Export(ExportArgs),
    /// Copy every stream of a snapshot file into Redis (a stream already there is left as it is).
    Import(ImportArgs),
}

#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// redis://[:PASSWORD@]HOST:PORT[/DB] (rediss:// for TLS).
    #[arg(long, env = "EXPECTD_STATE")]
    pub from: StateLocation,
    /// The snapshot file to write (its generation before is kept as FILE.prev).
    #[arg(long)]
    pub out: PathBuf,
    /// The models the replicas serve, as `serve --models`.
    #[arg(long, env = "EXPECTD_MODELS")]
    pub models: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct ImportArgs {
    /// A snapshot file (`serve --snapshot`, or `state export`).
    pub file: PathBuf,
    /// redis://[:PASSWORD@]HOST:PORT[/DB] (rediss:// for TLS).
    #[arg(long, env = "EXPECTD_STATE")]
    pub to: StateLocation,
    /// The models the snapshot's streams were stepped with, as `serve --models`.
    #[arg(long, env = "EXPECTD_MODELS")]
    pub models: Option<PathBuf>,
    /// Seconds after which an imported stream's key expires unless a frame comes, as `serve --idle-ttl`.
    #[arg(long, env = "EXPECTD_IDLE_TTL", default_value_t = crate::server::DEFAULT_IDLE_TTL_SECONDS)]
    pub idle_ttl: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum TransferError {
    #[error("loading models: {0}")]
    Models(#[from] ModelFileError),
    #[error(transparent)]
    Snapshot(#[from] SnapshotError),
    #[error(transparent)]
    Setup(#[from] RedisSetupError),
    #[error(transparent)]
    State(#[from] StreamError),
    #[error("give a redis:// or rediss:// URL, not `memory`")]
    NotRedis,
    #[error("runtime: {0}")]
    Runtime(std::io::Error),
}

pub fn run(command: &StateCommand) -> Result<(), TransferError> {
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().map_err(TransferError::Runtime)?;
    runtime.block_on(async {
        match command {
            StateCommand::Export(args) => export(args).await,
            StateCommand::Import(args) => import(args).await,
        }
    })
}

/// A store that holds whatever a snapshot or Redis holds.
fn unbounded() -> Store {
    let idle_ttl = std::time::Duration::from_secs(u64::MAX / 4);
    Store::new(StoreConfig { max_streams: usize::MAX, idle_ttl, compact_after: idle_ttl, max_pending: 1 })
}

fn connect(location: &StateLocation, idle_ttl: std::time::Duration) -> Result<RedisState, TransferError> {
    let StateLocation::Redis(url) = location else { return Err(TransferError::NotRedis) };
    let config = RedisConfig { url: url.clone(), idle_ttl, max_cached: 1 };
    Ok(RedisState::new(config, Arc::new(Unobserved))?)
}

async fn export(args: &ExportArgs) -> Result<(), TransferError> {
    let catalog = Catalog::new(builtin::models(args.models.as_deref())?)?;
    let redis = connect(&args.from, std::time::Duration::from_secs(1))?;
    let store = unbounded();
    let load = redis.export(&store, &catalog).await?;
    let written = store.save_snapshot(&args.out)?;
    info!(path = %args.out.display(), streams = written, left_out = load.dropped, "Exported.");
    println!("{written} streams written to {} ({} left out: their model is not served here)", args.out.display(), load.dropped);
    Ok(())
}

async fn import(args: &ImportArgs) -> Result<(), TransferError> {
    let catalog = Catalog::new(builtin::models(args.models.as_deref())?)?;
    let store = unbounded();
    let load = store.load_snapshot(&args.file, &catalog)?;
    let redis = connect(&args.to, std::time::Duration::from_secs(args.idle_ttl))?;
    let (copied, present) = redis.import(&store).await?;
    println!(
        "{copied} streams copied to Redis, {present} already there and left alone, {} left out (their model is not served here)",
        load.dropped
    );
    Ok(())
}
