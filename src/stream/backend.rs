//! Where a server's streams live, chosen at start: this process's memory ([`Store`]) or Redis,
//! shared by every replica ([`RedisState`]). The server calls both the same way; frames come
//! from the step threads, the rest from async handlers.

use std::str::FromStr;
use std::sync::Arc;

use super::redis::RedisState;
use super::{Catalog, CatalogModel, LastFrame, Processed, Store, StreamError, StreamId, StreamSummary};

/// `--state`: `memory`, or a `redis://` / `rediss://` URL.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum StateLocation {
    Memory,
    Redis(String),
}

impl FromStr for StateLocation {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        match text {
            "memory" => Ok(StateLocation::Memory),
            url if url.starts_with("redis://") || url.starts_with("rediss://") => Ok(StateLocation::Redis(url.to_string())),
            _ => Err("give `memory`, or redis://[:PASSWORD@]HOST:PORT[/DB] (rediss:// for TLS)".into()),
        }
    }
}

impl std::fmt::Display for StateLocation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StateLocation::Memory => f.write_str("memory"),
            // Never the URL itself: it may hold a password.
            StateLocation::Redis(_) => f.write_str("redis"),
        }
    }
}

/// One page of the stream listing and the `after` of the next (`None`: the last page).
pub type Page = (Vec<StreamSummary>, Option<String>);

#[derive(Clone)]
pub enum Streams {
    Memory(Store),
    Redis(RedisState),
}

impl Streams {
    /// Runs one frame; on a step thread only (the Redis backend blocks it for its round trips).
    /// `named`: the frame named its model (only such a frame may start a stream).
    pub fn submit(
        &self,
        id: &StreamId,
        model: &Arc<CatalogModel>,
        named: bool,
        seq: Option<u64>,
        frame: &[f32],
        catalog: &Catalog,
    ) -> Result<Processed, StreamError> {
        match self {
            Streams::Memory(store) => store.submit(id, model, seq, frame),
            Streams::Redis(redis) => redis.submit(id, model, named, seq, frame, catalog),
        }
    }

    /// Starts stream `id` again with this frame (see [`Store::restart`]); on a step thread only.
    pub fn restart(
        &self,
        id: &StreamId,
        model: &Arc<CatalogModel>,
        seq: Option<u64>,
        frame: &[f32],
        catalog: &Catalog,
    ) -> Result<Processed, StreamError> {
        match self {
            Streams::Memory(store) => store.restart(id, model, seq, frame),
            Streams::Redis(redis) => redis.restart(id, model, seq, frame, catalog),
        }
    }

    /// The model a stream is bound to, if it exists; on a step thread only.
    pub fn model_of(&self, id: &StreamId, catalog: &Catalog) -> Result<Option<Arc<CatalogModel>>, StreamError> {
        match self {
            Streams::Memory(store) => Ok(store.model_of(id)),
            Streams::Redis(redis) => redis.model_of(id, catalog),
        }
    }

    pub async fn summary(&self, id: &StreamId) -> Result<Option<StreamSummary>, StreamError> {
        match self {
            Streams::Memory(store) => Ok(store.summary(id)),
            Streams::Redis(redis) => redis.summary(id).await,
        }
    }

    pub async fn last_frame(&self, id: &StreamId, catalog: &Catalog) -> Result<Option<LastFrame>, StreamError> {
        match self {
            Streams::Memory(store) => Ok(store.last_frame(id)),
            Streams::Redis(redis) => redis.last_frame(id, catalog).await,
        }
    }

    /// Forgets a stream; `false` when there was none.
    pub async fn delete(&self, id: &StreamId) -> Result<bool, StreamError> {
        match self {
            Streams::Memory(store) => Ok(store.delete(id)),
            Streams::Redis(redis) => redis.delete(id).await,
        }
    }

    /// Up to `limit` streams after `after` (in memory: a name, and pages in name order; in Redis:
    /// a SCAN cursor), whose names start with `prefix`.
    pub async fn list(&self, after: Option<&str>, prefix: Option<&str>, limit: usize) -> Result<Page, StreamError> {
        match self {
            Streams::Memory(store) => {
                let page = store.list(after, prefix, limit);
                let next = if page.len() == limit { page.last().map(|s| s.id.as_str().to_string()) } else { None };
                Ok((page, next))
            }
            Streams::Redis(redis) => redis.list(after, prefix, limit).await,
        }
    }

    /// Whether the state answers now (a readiness probe's question).
    pub async fn reachable(&self) -> bool {
        match self {
            Streams::Memory(store) => store.reachable(),
            Streams::Redis(redis) => redis.reachable().await,
        }
    }

    /// Streams held here (in Redis mode, those this replica caches).
    pub fn len(&self) -> usize {
        match self {
            Streams::Memory(store) => store.len(),
            Streams::Redis(redis) => redis.cached(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The in-memory store (snapshots, sweeps and eviction counts are its own).
    pub fn memory(&self) -> Option<&Store> {
        match self {
            Streams::Memory(store) => Some(store),
            Streams::Redis(_) => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::StateLocation;

    #[test]
    fn a_state_location_is_memory_or_a_redis_url_and_shows_no_password() {
        assert_eq!("memory".parse(), Ok(StateLocation::Memory));
        for url in ["redis://127.0.0.1:6379", "rediss://:secret@host:6380/2"] {
            let location: StateLocation = url.parse().expect("a Redis URL");
            assert_eq!(location, StateLocation::Redis(url.into()));
            assert_eq!(location.to_string(), "redis");
        }
        for bad in ["", "Memory", "redis:/x", "http://host:6379", "file:///tmp/x"] {
            assert!(bad.parse::<StateLocation>().is_err(), "{bad:?}");
        }
    }
}
