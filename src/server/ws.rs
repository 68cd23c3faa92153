//! `GET /v1/streams/{stream}/ws`: one WebSocket per stream. Messages are handled one at a time
//! in arrival order, so replies come back in order; a burst already read is stepped as one job
//! on the step pool and its replies are written together and flushed once.
//!
//! A socket is closed with 1009 and a reason when a message is over `--max-body`, with 1000
//! after `--ws-idle-timeout` without a message (pings count), and with 1001 on shutdown; a
//! client that stops reading its replies is dropped after the same idle timeout.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Instant;

use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::extract::State;
use axum::response::Response;
use axum::Extension;
use bytes::Bytes;
use futures_util::{FutureExt, SinkExt, StreamExt};
use tokio_tungstenite::tungstenite;
use tracing::info;

use super::access::{WS_PROTOCOL, WS_ROUTE};
use super::access_log::{self, loggable, Line};
use super::app::{stopped, App};
use super::codec::Fields;
use super::error::ApiError;
use super::extract::{QueryOf, StreamPath};
use super::frame::{json_request, process, resolve_model, FrameBody};
use super::listen::Peer;
use super::metrics::Transport;
use super::wire::FrameQuery;
use crate::auth::Principal;
use crate::stream::{CatalogModel, StreamId};

/// tungstenite zero-fills its read buffer's spare room before every read: a buffer far larger
/// than a frame (its default is 128 KiB) costs that on every message.
const READ_BUFFER: usize = 32 * 1024;

/// Most messages stepped as one job: a long burst does not hold a step thread from the others.
const MAX_BATCH: usize = 32;

/// WebSocket close codes.
const NORMAL: u16 = 1000;
const GOING_AWAY: u16 = 1001;
const TOO_BIG: u16 = 1009;

pub async fn upgrade(
    State(app): State<Arc<App>>,
    principal: Option<Extension<Principal>>,
    peer: Option<Extension<Peer>>,
    StreamPath(id): StreamPath,
    QueryOf(q): QueryOf<FrameQuery>,
    ws: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Result<Response, ApiError> {
    let fields = Fields::parse(q.fields.as_deref())?;
    let model = resolve_model(&app, q.model.as_deref())?;
    let ws = ws.map_err(|_| ApiError::NotWebSocket)?;
    let session = Session {
        app: app.clone(),
        id,
        model,
        fields,
        principal: principal.map(|Extension(p)| p),
        peer: peer.map(|Extension(p)| p.0),
    };
    Ok(ws
        .max_message_size(app.max_body)
        .max_frame_size(app.max_body)
        .read_buffer_size(READ_BUFFER)
        // A browser that offers `bearer.TOKEN` must offer this too: the token is never echoed.
        .protocols([WS_PROTOCOL])
        .on_upgrade(move |socket| run(Arc::new(session), socket)))
}

struct Session {
    app: Arc<App>,
    id: StreamId,
    model: Option<Arc<CatalogModel>>,
    fields: Fields,
    principal: Option<Principal>,
    peer: Option<SocketAddr>,
}

/// Counts an open socket until dropped, so a panicking session still uncounts itself.
struct Open(Arc<App>);

impl Drop for Open {
    fn drop(&mut self) {
        self.0.metrics.ws_connections().decrement(1);
    }
}

/// A message to step: JSON text or little-endian f32.
enum Input {
    Text(Bytes),
    Binary(Bytes),
}

/// How a socket ended, for its log line.
#[derive(Clone, Copy)]
enum End {
    ClientClosed,
    Broken,
    TooBig,
    Idle,
    Unread,
    Shutdown,
}

impl End {
    fn name(self) -> &'static str {
        match self {
            End::ClientClosed => "client_closed",
            End::Broken => "connection_error",
            End::TooBig => "message_too_large",
            End::Idle => "idle_timeout",
            End::Unread => "send_timeout",
            End::Shutdown => "shutdown",
        }
    }
}

fn too_big(error: &axum::Error) -> bool {
    let inner = std::error::Error::source(error).and_then(|e| e.downcast_ref::<tungstenite::Error>());
    matches!(inner, Some(tungstenite::Error::Capacity(_)))
}

async fn run(session: Arc<Session>, socket: WebSocket) {
    let app = session.app.clone();
    app.metrics.ws_connections().increment(1);
    let _open = Open(app.clone());
    let opened = Instant::now();
    let (stream, peer, principal) = (
        session.id.as_str(),
        session.peer.map(|p| p.to_string()).unwrap_or_default(),
        session.principal.as_ref().map_or("", |p| p.name()),
    );
    info!(stream, peer, principal, "WebSocket opened.");
    let idle = app.ws_idle_timeout;
    let (mut sink, mut incoming) = socket.split();
    let (mut frames, mut rejected) = (0u64, 0u64);
    let end = 'socket: loop {
        let first = tokio::select! {
            message = tokio::time::timeout(idle, incoming.next()) => match message {
                Ok(message) => message,
                Err(_) => {
                    let reason = format!("no message for {} s", idle.as_secs_f64());
                    let _ = tokio::time::timeout(idle, sink.send(close(NORMAL, &reason))).await;
                    break End::Idle;
                }
            },
            _ = stopped(app.shutdown.clone()) => {
                let _ = tokio::time::timeout(idle, sink.send(close(GOING_AWAY, "server shutting down"))).await;
                break End::Shutdown;
            }
        };
        // The burst already read, up to MAX_BATCH messages, and how the socket ends after it.
        let mut batch = Vec::new();
        let mut ending = None;
        let mut next = first;
        loop {
            match next {
                Some(Ok(Message::Text(text))) => batch.push(Input::Text(Bytes::from(text))),
                Some(Ok(Message::Binary(bytes))) => batch.push(Input::Binary(bytes)),
                Some(Ok(Message::Ping(_) | Message::Pong(_))) => {}
                Some(Ok(Message::Close(_))) | None => ending = Some(End::ClientClosed),
                Some(Err(e)) if too_big(&e) => ending = Some(End::TooBig),
                // The client broke the protocol or the connection.
                Some(Err(_)) => ending = Some(End::Broken),
            }
            if ending.is_some() || batch.len() >= MAX_BATCH {
                break;
            }
            match incoming.next().now_or_never() {
                Some(message) => next = message,
                None => break,
            }
        }
        if !batch.is_empty() {
            let count = batch.len() as u64;
            let replies = session.clone().step(batch).await;
            frames += count;
            for (reply, ok) in replies {
                rejected += u64::from(!ok);
                if sink.feed(Message::Text(reply.into())).await.is_err() {
                    break 'socket End::Broken;
                }
            }
            match tokio::time::timeout(idle, sink.flush()).await {
                Ok(Ok(())) => {}
                Ok(Err(_)) => break End::Broken,
                Err(_) => break End::Unread,
            }
        }
        match ending {
            Some(End::TooBig) => {
                let reason = format!("message larger than {} bytes (--max-body)", app.max_body);
                let _ = tokio::time::timeout(idle, sink.send(close(TOO_BIG, &reason))).await;
                break End::TooBig;
            }
            Some(end) => break end,
            None => {}
        }
    };
    let seconds = opened.elapsed().as_secs_f64();
    info!(stream, peer, principal, frames, rejected, seconds, reason = end.name(), "WebSocket closed.");
}

fn close(code: u16, reason: &str) -> Message {
    Message::Close(Some(CloseFrame { code, reason: reason.into() }))
}

impl Session {
    /// The replies to a burst, in order, each with whether it was a frame's reply (not an error).
    async fn step(self: Arc<Self>, batch: Vec<Input>) -> Vec<(String, bool)> {
        let count = batch.len();
        // Rate allowances are taken here, so a refused frame never waits for a step thread.
        let admitted: Vec<Result<Input, ApiError>> = batch
            .into_iter()
            .map(|input| match &self.principal {
                Some(p) => self.app.access.admit_frame(p, self.peer.map(|a| a.ip())).map(|()| input),
                None => Ok(input),
            })
            .collect();
        let worker = self.clone();
        let job = self.app.pool.try_run(move || admitted.into_iter().map(|input| worker.frame(input)).collect::<Vec<_>>());
        let results = match job {
            Ok(job) => job.await.unwrap_or_else(|_| (0..count).map(|_| Err(ApiError::Internal)).collect()),
            Err(_) => (0..count).map(|_| Err(ApiError::Overloaded)).collect(),
        };
        results
            .into_iter()
            .map(|result| match result {
                Ok(reply) => (reply, true),
                Err(e) => {
                    self.rejected(&e);
                    (e.to_json(), false)
                }
            })
            .collect()
    }

    /// One message's reply; counts and times it (on a step thread).
    fn frame(&self, input: Result<Input, ApiError>) -> Result<String, ApiError> {
        let start = Instant::now();
        let reply = input.and_then(|input| match input {
            Input::Text(text) => self.reply(&text, true),
            Input::Binary(bytes) => self.reply(&bytes, false),
        });
        self.app.metrics.ws_message(start.elapsed().as_secs_f64());
        reply
    }

    fn rejected(&self, e: &ApiError) {
        self.app.metrics.rejected(e.code());
        let line = Line {
            route: WS_ROUTE,
            method: "ws",
            stream: Some(loggable(self.id.as_str())),
            peer: self.peer,
            principal: self.principal.as_ref().map(Principal::name),
            status: e.status().as_u16(),
            code: Some(e.code()),
            ms: 0.0,
        };
        access_log::write(&self.app.log_throttle, &line);
    }

    fn reply(&self, payload: &[u8], text: bool) -> Result<String, ApiError> {
        let app = &self.app;
        if !text {
            return process(
                app,
                &self.id,
                self.model.as_ref(),
                None,
                FrameBody::Binary(payload),
                self.fields,
                Transport::WebSocket,
            );
        }
        let request = json_request(payload)?;
        let model = match request.model.as_deref() {
            Some(name) => resolve_model(app, Some(name))?,
            None => self.model.clone(),
        };
        process(app, &self.id, model.as_ref(), request.seq, FrameBody::Values(request.frame), self.fields, Transport::WebSocket)
    }
}
