//! The access log and the request metrics, in one middleware around every route.
//!
//! At INFO: one line per rejected request (status 4xx/5xx), per DELETE, and (from `ws`) per
//! WebSocket opened and closed, each with the route, stream, peer, principal, status, error code
//! and latency. Accepted frames and other successes are DEBUG. Shedding (`overloaded`,
//! `rate_limited`) comes in floods exactly when the server is busiest, so those lines are
//! written at most once a second, each saying how many were left out.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

use axum::extract::{MatchedPath, Request, State};
use axum::http::{Method, StatusCode};
use axum::middleware::Next;
use axum::response::Response;
use tracing::{debug, info, warn};

use super::error::ErrorCode;
use super::listen::Peer;
use super::App;
use crate::auth::Principal;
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
fn stream_of(path: &str) -> Option<&str> {
    path.strip_prefix("/v1/streams/").map(|rest| loggable(rest.split('/').next().unwrap_or(rest)))
}

/// One line for a rejected request or WebSocket message.
#[allow(clippy::too_many_arguments)]
pub fn rejected(
    app: &App,
    route: &str,
    method: &str,
    stream: Option<&str>,
    peer: Option<std::net::SocketAddr>,
    principal: Option<&str>,
    status: u16,
    code: &str,
    ms: f64,
) {
    let stream = stream.unwrap_or("");
    let peer = peer.map(|p| p.to_string()).unwrap_or_default();
    let principal = principal.unwrap_or("");
    if is_shedding(code) {
        if let Some(left_out) = app.log_throttle.pass() {
            info!(route, method, stream, peer, principal, status, code, ms, left_out, "Request shed.");
        }
    } else if status >= 500 {
        warn!(route, method, stream, peer, principal, status, code, ms, "Request failed.");
    } else {
        info!(route, method, stream, peer, principal, status, code, ms, "Request rejected.");
    }
}

/// Records every request's duration by route, and logs it (see the module notes).
pub async fn record(State(app): State<Arc<App>>, request: Request, next: Next) -> Response {
    let start = Instant::now();
    let method = request.method().clone();
    let peer = request.extensions().get::<Peer>().map(|p| p.0);
    // A cheap clone (shared bytes), for the stream name of a log line.
    let uri = request.uri().clone();
    let response = next.run(request).await;
    let seconds = start.elapsed().as_secs_f64();
    let route = response.extensions().get::<MatchedPath>().map_or("unmatched", |p| p.as_str());
    let status = response.status();
    app.metrics.request(route, method.as_str(), status.as_u16(), seconds);
    let stream = stream_of(uri.path());
    let principal = response.extensions().get::<Principal>().map(Principal::name);
    let ms = seconds * 1000.0;
    if status.is_client_error() || status.is_server_error() {
        let code = response.extensions().get::<ErrorCode>().map_or("", |c| c.0);
        rejected(&app, route, method.as_str(), stream, peer, principal, status.as_u16(), code, ms);
    } else if method == Method::DELETE {
        let status = status.as_u16();
        info!(route, method = %method, stream = stream.unwrap_or(""), peer = peer.map(|p| p.to_string()).unwrap_or_default(), principal = principal.unwrap_or(""), status, ms, "Stream deleted.");
    } else if status != StatusCode::SWITCHING_PROTOCOLS {
        debug!(route, method = %method, stream = stream.unwrap_or(""), status = status.as_u16(), ms, "Request.");
    }
    response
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
