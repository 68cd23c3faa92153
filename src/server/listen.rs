//! Accepting and keeping connections: the accept loop, the connection cap, TLS, the per-phase
//! timeouts, and JSON bodies on the errors hyper answers by itself.
//!
//! A connection is always in one phase, and each phase has its own limit:
//! - `Head`: from connect, or from the first byte after an idle spell, until a request's headers
//!   are complete: `header` (slowloris).
//! - `Busy`: a request is being served. Reading its body is bounded by the body timeout (in the
//!   frame route); writing the reply by `idle` for as long as the client reads nothing.
//! - `Idle`: between requests on a keep-alive connection: `idle`.
//! - `Upgraded`: a WebSocket, which keeps its own idle timeout (see `ws`).
//!
//! Phases change inside the connection's own poll (reading, the router's call, the reply body's
//! drop), so the one timer per connection is re-armed right after the change, exactly.
//!
//! Past `max_connections` a new connection gets a `503 too_many_connections` JSON reply (plain
//! TCP) or is closed (TLS: answering would cost a handshake per refusal). The cap holds the
//! connection's file descriptor for as long as it lives, WebSockets included, and stays below
//! the process's open-files limit so the other listener, snapshots and model files still open.

use std::future::{poll_fn, Future};
use std::io;
use std::net::SocketAddr;
use std::pin::{pin, Pin};
use std::sync::atomic::{AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use axum::body::Body;
use axum::Router;
use bytes::Bytes;
use http_body_util::BodyExt;
use hyper::body::{Frame, Incoming, SizeHint};
use hyper_util::rt::TokioIo;
use tokio::io::{AsyncRead, AsyncWrite, AsyncWriteExt, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{watch, OwnedSemaphorePermit, Semaphore};
use tokio::time::Instant;
use tower::ServiceExt;
use tracing::{debug, info, warn};

use super::error::ApiError;
use super::metrics::Connections;
use super::tls::Tls;

/// Refused connections answered at once (each holds its socket briefly while the reply drains).
pub const MAX_REFUSING: usize = 64;
/// How long a refused connection is given to take its 503.
const REFUSAL_LINGER: Duration = Duration::from_millis(200);

/// The peer of the connection a request came on (a request extension).
#[derive(Clone, Copy, Debug)]
pub struct Peer(pub SocketAddr);

#[derive(Clone, Copy, Debug)]
pub struct Timeouts {
    pub header: Duration,
    pub idle: Duration,
}

/// One listener: where it accepts, how many it keeps, and how long it waits.
pub struct Listener {
    pub tcp: TcpListener,
    pub tls: Option<Arc<Tls>>,
    pub max_connections: usize,
    pub timeouts: Timeouts,
    pub metrics: Arc<Connections>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
enum Phase {
    Head = 0,
    Busy = 1,
    Idle = 2,
    Upgraded = 3,
}

/// Why a connection was closed by the server.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Closed {
    HeaderTimeout,
    IdleTimeout,
    SendTimeout,
    TlsHandshake,
}

impl Closed {
    pub fn name(self) -> &'static str {
        match self {
            Closed::HeaderTimeout => "header_timeout",
            Closed::IdleTimeout => "idle_timeout",
            Closed::SendTimeout => "send_timeout",
            Closed::TlsHandshake => "tls_handshake",
        }
    }
}

/// A connection's phase and since when, shared by its IO, its service and its timer; all three
/// run inside the connection's task, so relaxed atomics suffice.
struct Watch {
    epoch: Instant,
    phase: AtomicU8,
    since_ms: AtomicU64,
    /// When a write last found the socket full and has not gone through since (0: none).
    stalled_ms: AtomicU64,
}

impl Watch {
    fn new(epoch: Instant) -> Watch {
        let watch =
            Watch { epoch, phase: AtomicU8::new(Phase::Head as u8), since_ms: AtomicU64::new(0), stalled_ms: AtomicU64::new(0) };
        watch.since_ms.store(watch.now_ms(), Ordering::Relaxed);
        watch
    }

    fn now_ms(&self) -> u64 {
        // Never 0, which `stalled_ms` reserves for "not stalled".
        self.epoch.elapsed().as_millis() as u64 + 1
    }

    fn phase(&self) -> Phase {
        match self.phase.load(Ordering::Relaxed) {
            0 => Phase::Head,
            1 => Phase::Busy,
            2 => Phase::Idle,
            _ => Phase::Upgraded,
        }
    }

    fn enter(&self, phase: Phase) {
        self.phase.store(phase as u8, Ordering::Relaxed);
        self.since_ms.store(self.now_ms(), Ordering::Relaxed);
    }

    /// When the current phase runs out, and what closing then would be called.
    fn deadline(&self, t: Timeouts) -> Option<(Instant, Closed)> {
        let at = |ms: u64, limit: Duration| self.epoch + Duration::from_millis(ms) + limit;
        match self.phase() {
            Phase::Head => Some((at(self.since_ms.load(Ordering::Relaxed), t.header), Closed::HeaderTimeout)),
            Phase::Idle => Some((at(self.since_ms.load(Ordering::Relaxed), t.idle), Closed::IdleTimeout)),
            Phase::Busy => match self.stalled_ms.load(Ordering::Relaxed) {
                0 => None,
                ms => Some((at(ms, t.idle), Closed::SendTimeout)),
            },
            Phase::Upgraded => None,
        }
    }
}

/// Accepts until `stopping` turns true, then waits for every connection to end (the caller
/// bounds the wait). Connections see `stopping` too: they finish the request in hand and close.
pub async fn serve(listener: Listener, router: Router, stopping: watch::Receiver<bool>) {
    let Listener { tcp, tls, max_connections, timeouts, metrics } = listener;
    let slots = Arc::new(Semaphore::new(max_connections));
    let refusing = Arc::new(Semaphore::new(MAX_REFUSING));
    let epoch = Instant::now();
    let mut stop = pin!(super::app::stopped(stopping.clone()));
    loop {
        let accepted = tokio::select! {
            accepted = tcp.accept() => accepted,
            _ = &mut stop => break,
        };
        let (socket, peer) = match accepted {
            Ok(pair) => pair,
            Err(e) => {
                // Out of file descriptors or a connection reset before it was taken: the
                // listener itself is fine, and a tight retry would spin.
                warn!(error = %e, "Accept failed.");
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            }
        };
        let _ = socket.set_nodelay(true);
        let Some(slot) = Slot::take(&slots, &metrics) else {
            debug!(%peer, "Connection refused: too many connections.");
            if tls.is_none() {
                if let Ok(turn) = refusing.clone().try_acquire_owned() {
                    tokio::spawn(refuse(socket, bare_reply(&ApiError::TooManyConnections), turn));
                }
            }
            continue;
        };
        let connection = Connection {
            router: router.clone(),
            tls: tls.clone(),
            timeouts,
            metrics: metrics.clone(),
            stopping: stopping.clone(),
            watch: Arc::new(Watch::new(epoch)),
            peer,
        };
        tokio::spawn(connection.run(socket, slot));
    }
    // Every slot back means every connection, WebSockets included, has ended.
    let _ = slots.acquire_many(max_connections as u32).await;
}

/// A refusal for a connection over the cap (a plain `503`; the gRPC listener's HTTP/2 `GOAWAY`),
/// then a short wait for the client to take it (closing on unread request bytes would reset the
/// connection and lose the reply). `_turn` is one of [`MAX_REFUSING`].
pub async fn refuse(mut socket: TcpStream, reply: Vec<u8>, _turn: OwnedSemaphorePermit) {
    let _ = tokio::time::timeout(REFUSAL_LINGER, async {
        socket.write_all(&reply).await?;
        socket.shutdown().await?;
        let mut sink = [0u8; 1024];
        while tokio::io::AsyncReadExt::read(&mut socket, &mut sink).await? > 0 {}
        io::Result::Ok(())
    })
    .await;
}

/// A complete HTTP/1.1 reply with the error's JSON body, closing the connection.
fn bare_reply(error: &ApiError) -> Vec<u8> {
    let body = error.to_json();
    let status = error.status();
    let mut head = format!(
        "HTTP/1.1 {} {}\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n",
        status.as_u16(),
        status.canonical_reason().unwrap_or(""),
        body.len()
    );
    if status == axum::http::StatusCode::SERVICE_UNAVAILABLE {
        head.push_str(&format!("retry-after: {}\r\n", super::RETRY_AFTER_SECONDS));
    }
    head.push_str("\r\n");
    let mut reply = head.into_bytes();
    reply.extend_from_slice(body.as_bytes());
    reply
}

struct Connection {
    router: Router,
    tls: Option<Arc<Tls>>,
    timeouts: Timeouts,
    metrics: Arc<Connections>,
    stopping: watch::Receiver<bool>,
    watch: Arc<Watch>,
    peer: SocketAddr,
}

impl Connection {
    async fn run(self, socket: TcpStream, slot: Slot) {
        match self.tls.clone() {
            None => self.serve(socket, slot).await,
            Some(tls) => match tokio::time::timeout(self.timeouts.header, tls.acceptor().accept(socket)).await {
                Ok(Ok(stream)) => self.serve(stream, slot).await,
                Ok(Err(e)) => {
                    debug!(peer = %self.peer, error = %e, "TLS handshake failed.");
                    self.metrics.closed(Closed::TlsHandshake.name());
                }
                Err(_) => self.metrics.closed(Closed::TlsHandshake.name()),
            },
        }
    }

    async fn serve<IO>(self, io: IO, slot: Slot)
    where
        IO: AsyncRead + AsyncWrite + Unpin + Send + 'static,
    {
        let Connection { router, timeouts, metrics, stopping, watch, peer, .. } = self;
        let io = Watched { io, watch: watch.clone(), peer, metrics: metrics.clone(), rewrite: None, _slot: slot };
        let service_watch = watch.clone();
        let service = hyper::service::service_fn(move |mut request: hyper::Request<Incoming>| {
            service_watch.enter(Phase::Busy);
            request.extensions_mut().insert(Peer(peer));
            let watch = service_watch.clone();
            let call = router.clone().oneshot(request.map(Body::new));
            async move {
                let response = call.await?;
                if response.status() == axum::http::StatusCode::SWITCHING_PROTOCOLS {
                    watch.enter(Phase::Upgraded);
                    return Ok::<_, std::convert::Infallible>(response);
                }
                Ok(response.map(|body| Body::new(IdleWhenDone { body, watch })))
            }
        });
        let mut http = hyper::server::conn::http1::Builder::new();
        // Our own timer (see the module notes) measures the header phase; hyper's would also run
        // while a keep-alive connection is idle.
        http.header_read_timeout(None).keep_alive(true);
        let conn = http.serve_connection(TokioIo::new(io), service).with_upgrades();
        let mut conn = pin!(conn);
        let mut stop = pin!(super::app::stopped(stopping));
        let mut stopping_now = false;
        let far = Instant::now() + Duration::from_secs(86_400 * 365);
        let mut timer = pin!(tokio::time::sleep_until(far));
        let mut armed = far;
        let outcome = poll_fn(|cx: &mut Context<'_>| loop {
            if let Poll::Ready(result) = conn.as_mut().poll(cx) {
                return Poll::Ready(result.err().map(|e| e.to_string()));
            }
            if !stopping_now && stop.as_mut().poll(cx).is_ready() {
                stopping_now = true;
                conn.as_mut().graceful_shutdown();
                continue;
            }
            // A phase without a limit leaves the timer as it is; it is checked when it fires.
            if let Some((deadline, _)) = watch.deadline(timeouts) {
                if deadline != armed {
                    timer.as_mut().reset(deadline);
                    armed = deadline;
                }
            }
            if timer.as_mut().poll(cx).is_ready() {
                match watch.deadline(timeouts) {
                    Some((deadline, reason)) if deadline <= Instant::now() => {
                        metrics.closed(reason.name());
                        debug!(%peer, reason = reason.name(), "Connection closed.");
                        return Poll::Ready(None);
                    }
                    later => {
                        armed = later.map_or(far, |(deadline, _)| deadline);
                        timer.as_mut().reset(armed);
                        continue;
                    }
                }
            }
            return Poll::Pending;
        })
        .await;
        if let Some(error) = outcome {
            debug!(%peer, %error, "Connection ended with an error.");
        }
    }
}

/// A reply body that puts its connection back to `Idle` once hyper is done with it.
struct IdleWhenDone {
    body: Body,
    watch: Arc<Watch>,
}

impl Drop for IdleWhenDone {
    fn drop(&mut self) {
        self.watch.enter(Phase::Idle);
    }
}

impl hyper::body::Body for IdleWhenDone {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Result<Frame<Bytes>, axum::Error>>> {
        Pin::new(&mut self.body).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.body.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.body.size_hint()
    }
}

/// The socket as hyper sees it: marks the start of a request's head, notes stalled writes, holds
/// the connection's slot for as long as the socket lives (through a WebSocket upgrade too), and
/// gives the bare error replies hyper writes on its own (a request line over 64 KiB, oversized
/// or malformed headers) the JSON error body every other error has.
struct Watched<IO> {
    io: IO,
    watch: Arc<Watch>,
    peer: SocketAddr,
    metrics: Arc<Connections>,
    /// Our reply in place of hyper's, and how much of it is written.
    rewrite: Option<(Vec<u8>, usize)>,
    _slot: Slot,
}

/// A connection's place under its listener's cap and in the open-connections gauge, held by its
/// socket for as long as it lives.
pub struct Slot {
    _permit: OwnedSemaphorePermit,
    _open: super::metrics::OpenConnection,
}

impl Slot {
    /// A place under the cap `slots`, counted as open; `None`, counted as refused, when the cap
    /// is reached.
    pub fn take(slots: &Arc<Semaphore>, metrics: &Connections) -> Option<Slot> {
        match slots.clone().try_acquire_owned() {
            Ok(permit) => Some(Slot { _permit: permit, _open: metrics.opened() }),
            Err(_) => {
                metrics.refused();
                None
            }
        }
    }
}

/// hyper's own error replies: a status line, `content-length: 0`, no body. Ours always carry a
/// JSON body, so nothing we send looks like this.
fn hyper_error(head: &[u8]) -> Option<ApiError> {
    let status = head.strip_prefix(b"HTTP/1.1 ").or_else(|| head.strip_prefix(b"HTTP/1.0 "))?;
    let error = match status.get(..4)? {
        b"400 " => ApiError::BadRequest,
        b"414 " => ApiError::UriTooLong,
        b"431 " => ApiError::HeadersTooLarge,
        _ => return None,
    };
    let empty = head.ends_with(b"\r\n\r\n") && head.windows(19).any(|w| w.eq_ignore_ascii_case(b"\r\ncontent-length: 0"));
    empty.then_some(error)
}

impl<IO: AsyncRead + AsyncWrite + Unpin> Watched<IO> {
    /// Writes our replacement of hyper's reply; `Ready` once all of it is out.
    fn poll_rewrite(&mut self, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        let Some((reply, written)) = &mut self.rewrite else { return Poll::Ready(Ok(())) };
        while *written < reply.len() {
            match Pin::new(&mut self.io).poll_write(cx, &reply[*written..]) {
                Poll::Ready(Ok(0)) => return Poll::Ready(Err(io::ErrorKind::WriteZero.into())),
                Poll::Ready(Ok(n)) => *written += n,
                Poll::Ready(Err(e)) => return Poll::Ready(Err(e)),
                Poll::Pending => return Poll::Pending,
            }
        }
        Poll::Ready(Ok(()))
    }

    fn note_write<T>(&self, result: &Poll<io::Result<T>>) {
        let stalled = &self.watch.stalled_ms;
        match result {
            Poll::Pending if stalled.load(Ordering::Relaxed) == 0 => stalled.store(self.watch.now_ms(), Ordering::Relaxed),
            Poll::Pending => {}
            Poll::Ready(_) => stalled.store(0, Ordering::Relaxed),
        }
    }

    /// hyper writes a reply head in one piece at the start of a write; only while the
    /// connection is reading a head (hyper refused it) can it be one of hyper's own.
    fn intercept(&mut self, first: &[u8]) {
        if self.rewrite.is_some() || self.watch.phase() != Phase::Head {
            return;
        }
        if let Some(error) = hyper_error(first) {
            info!(peer = %self.peer, status = error.status().as_u16(), code = error.code(), "Request rejected.");
            self.metrics.closed(error.code());
            self.rewrite = Some((bare_reply(&error), 0));
        }
    }
}

impl<IO: AsyncRead + AsyncWrite + Unpin> AsyncRead for Watched<IO> {
    fn poll_read(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        let result = Pin::new(&mut self.io).poll_read(cx, buf);
        if buf.filled().len() > before && self.watch.phase() == Phase::Idle {
            self.watch.enter(Phase::Head);
        }
        result
    }
}

impl<IO: AsyncRead + AsyncWrite + Unpin> AsyncWrite for Watched<IO> {
    fn poll_write(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<io::Result<usize>> {
        self.intercept(buf);
        if self.rewrite.is_some() {
            let this = &mut *self;
            return this.poll_rewrite(cx).map_ok(|()| buf.len());
        }
        let result = Pin::new(&mut self.io).poll_write(cx, buf);
        self.note_write(&result);
        result
    }

    fn poll_write_vectored(mut self: Pin<&mut Self>, cx: &mut Context<'_>, bufs: &[io::IoSlice<'_>]) -> Poll<io::Result<usize>> {
        if let Some(first) = bufs.iter().find(|b| !b.is_empty()) {
            self.intercept(first);
        }
        if self.rewrite.is_some() {
            let total = bufs.iter().map(|b| b.len()).sum();
            let this = &mut *self;
            return this.poll_rewrite(cx).map_ok(|()| total);
        }
        let result = Pin::new(&mut self.io).poll_write_vectored(cx, bufs);
        self.note_write(&result);
        result
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        let result = Pin::new(&mut self.io).poll_flush(cx);
        self.note_write(&result);
        result
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_shutdown(cx)
    }
}

/// Reads a request body whole within `within`, as the frame route does: a client that trickles
/// its body gets `408 body_timeout`, one that sends too much `413`.
pub async fn read_body(body: Body, limit: usize, within: Duration) -> Result<Bytes, ApiError> {
    let limited = http_body_util::Limited::new(body, limit);
    match tokio::time::timeout(within, limited.collect()).await {
        Err(_) => Err(ApiError::BodyTimeout { seconds: within.as_secs_f64() }),
        Ok(Ok(collected)) => Ok(collected.to_bytes()),
        Ok(Err(e)) if e.downcast_ref::<http_body_util::LengthLimitError>().is_some() => Err(ApiError::BodyTooLarge { limit }),
        Ok(Err(e)) => Err(ApiError::BadBody(e.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_hypers_bare_error_heads_are_rewritten() {
        let head = |s: &str| s.as_bytes().to_vec();
        let code = |h: &[u8]| hyper_error(h).map(|e| e.code());
        assert_eq!(code(&head("HTTP/1.1 414 URI Too Long\r\ncontent-length: 0\r\ndate: x\r\n\r\n")), Some("uri_too_long"));
        assert_eq!(
            code(&head("HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-length: 0\r\n\r\n")),
            Some("headers_too_large")
        );
        assert_eq!(code(&head("HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n")), Some("bad_request"));
        // Our own errors have bodies; other statuses are not hyper's.
        assert_eq!(code(&head("HTTP/1.1 400 Bad Request\r\ncontent-length: 70\r\n\r\n")), None);
        assert_eq!(code(&head("HTTP/1.1 404 Not Found\r\ncontent-length: 0\r\n\r\n")), None);
        assert_eq!(code(&head("HTTP/1.1 400 Bad Request\r\ncontent-length: 0\r\n\r\n{}")), None);
        assert_eq!(code(b"{\"error\"}"), None);
    }

    #[test]
    fn a_refusal_is_a_whole_reply_with_a_json_body() {
        let reply = String::from_utf8(bare_reply(&ApiError::TooManyConnections)).expect("utf-8");
        let (head, body) = reply.split_once("\r\n\r\n").expect("head and body");
        assert!(head.starts_with("HTTP/1.1 503 Service Unavailable\r\n") && head.contains("retry-after: 1"));
        assert!(head.contains(&format!("content-length: {}", body.len())));
        let json: serde_json::Value = serde_json::from_str(body).expect("JSON");
        assert_eq!(json["error"]["code"], "too_many_connections");
    }
}
