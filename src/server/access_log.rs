//! The access log: what one request or WebSocket message says at which level.
//!
//! At INFO: one line per rejected request (status 4xx/5xx), per DELETE, and (from `ws`) per
//! WebSocket opened and closed, each with the route, stream, peer, principal, status, error code
//! and latency. Accepted frames and other successes are DEBUG. Shedding (`overloaded`,
//! `rate_limited`) comes in floods exactly when the server is busiest, so those lines are
//! written at most once a second, each saying how many were left out. The request-timing
//! middleware (`routes::track`) and `ws` write the lines; this module decides what they say.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use tracing::{debug, info, warn};

use crate::stream::MAX_ID_LEN;

/// Lets one line a second through; counts the rest.
#[derive(Default)]
pub struct Throttle {
    second: AtomicU64,
    left_out: AtomicU64,
    epoch: std::sync::OnceLock<Instant>,
}

impl Throttle {
    /// `Some(lines left out since the last one)` when a line may be written now.
    pub fn pass(&self) -> Option<u64> {
        let second = self.epoch.get_or_init(Instant::now).elapsed().as_secs() + 1;
        let last = self.second.load(Ordering::Relaxed);
        if last != second && self.second.compare_exchange(last, second, Ordering::Relaxed, Ordering::Relaxed).is_ok() {
            return Some(self.left_out.swap(0, Ordering::Relaxed));
        }
        self.left_out.fetch_add(1, Ordering::Relaxed);
        None
    }
}

/// Error codes that come in floods when the server sheds load.
pub fn is_shedding(code: &str) -> bool {
    matches!(code, "overloaded" | "rate_limited" | "too_many_connections")
}

/// A stream name as it may appear in a log line: at most [`MAX_ID_LEN`] bytes of the raw path
/// segment (a name that long is rejected anyway; a 100 KB one must not fill the log).
pub fn loggable(name: &str) -> &str {
    match name.char_indices().nth(MAX_ID_LEN) {
        Some((cut, _)) => &name[..cut],
        None => name,
    }
}

/// The `{stream}` segment of a `/v1/streams/{stream}...` path.
pub fn stream_of(path: &str) -> Option<&str> {
    path.strip_prefix("/v1/streams/").map(|rest| loggable(rest.split('/').next().unwrap_or(rest)))
}

/// What a log line says about one request or WebSocket message.
pub struct Line<'a> {
    /// The matched route template, never the raw path (which may carry `?access_token=`).
    pub route: &'a str,
    pub method: &'a str,
    pub stream: Option<&'a str>,
    pub peer: Option<SocketAddr>,
    /// The token's `FILE:LINE` (never the token), or `anonymous`.
    pub principal: Option<&'a str>,
    pub status: u16,
    /// The error code of a rejection.
    pub code: Option<&'a str>,
    pub ms: f64,
}

/// Writes `line` at its level (see the module notes); `throttle` keeps shed lines to one a second.
pub fn write(throttle: &Throttle, line: &Line<'_>) {
    let Line { route, method, status, ms, .. } = *line;
    let stream = line.stream.unwrap_or("");
    let peer = line.peer.map(|p| p.to_string()).unwrap_or_default();
    let principal = line.principal.unwrap_or("");
    let code = line.code.unwrap_or("");
    if status >= 400 {
        if is_shedding(code) {
            if let Some(left_out) = throttle.pass() {
                info!(route, method, stream, peer, principal, status, code, ms, left_out, "Request shed.");
            }
        } else if status >= 500 {
            warn!(route, method, stream, peer, principal, status, code, ms, "Request failed.");
        } else {
            info!(route, method, stream, peer, principal, status, code, ms, "Request rejected.");
        }
    } else if method == "DELETE" {
        info!(route, method, stream, peer, principal, status, ms, "Stream deleted.");
    } else if status != 101 {
        debug!(route, method, stream, peer, principal, status, ms, "Request.");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_throttle_lets_one_line_a_second_through_and_counts_the_rest() {
        let t = Throttle::default();
        assert_eq!(t.pass(), Some(0));
        assert_eq!((t.pass(), t.pass()), (None, None));
        assert_eq!(t.left_out.load(Ordering::Relaxed), 2);
    }

    #[test]
    fn stream_names_in_logs_are_cut_short() {
        assert_eq!(stream_of("/v1/streams/cam1/frames"), Some("cam1"));
        assert_eq!(stream_of("/v1/streams/cam1"), Some("cam1"));
        assert_eq!(stream_of("/healthz"), None);
        let long = "x".repeat(100_000);
        assert_eq!(stream_of(&format!("/v1/streams/{long}/frames")).map(str::len), Some(MAX_ID_LEN));
    }
}
