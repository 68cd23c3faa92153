//! `GET /v1/streams/{stream}/ws`: one WebSocket per stream. Messages are handled one at a time
//! in arrival order, so replies come back in order; replies to a burst are written together and
//! flushed once the burst is read.

use std::sync::Arc;
use std::time::Instant;

use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::extract::State;
use axum::response::Response;
use futures_util::{FutureExt, SinkExt, StreamExt};

use super::app::{stopped, App};
use super::codec::Fields;
use super::error::ApiError;
use super::extract::{QueryOf, StreamPath};
use super::frame::{json_request, process, resolve_model, FrameBody};
use super::metrics::Transport;
use super::wire::FrameQuery;
use crate::stream::{CatalogModel, StreamId};

/// tungstenite zero-fills its read buffer's spare room before every read: a buffer far larger
/// than a frame (its default is 128 KiB) costs that on every message.
const READ_BUFFER: usize = 32 * 1024;

/// WebSocket close code "going away", sent when the server shuts down.
const GOING_AWAY: u16 = 1001;

pub async fn upgrade(
    State(app): State<Arc<App>>,
    StreamPath(id): StreamPath,
    QueryOf(q): QueryOf<FrameQuery>,
    ws: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Result<Response, ApiError> {
    let fields = Fields::parse(q.fields.as_deref())?;
    let model = resolve_model(&app, q.model.as_deref())?;
    let ws = ws.map_err(|_| ApiError::NotWebSocket)?;
    Ok(ws
        .max_message_size(app.max_body)
        .read_buffer_size(READ_BUFFER)
        .on_upgrade(move |socket| session(app, id, model, fields, socket)))
}

struct Session {
    app: Arc<App>,
    id: StreamId,
    model: Option<Arc<CatalogModel>>,
    fields: Fields,
}

/// Counts an open socket until dropped, so a panicking session still uncounts itself.
struct Open(Arc<App>);

impl Drop for Open {
    fn drop(&mut self) {
        self.0.metrics.ws_connections().decrement(1);
    }
}

async fn session(app: Arc<App>, id: StreamId, model: Option<Arc<CatalogModel>>, fields: Fields, socket: WebSocket) {
    app.metrics.ws_connections().increment(1);
    let _open = Open(app.clone());
    let session = Session { app: app.clone(), id, model, fields };
    let (mut sink, mut incoming) = socket.split();
    'socket: loop {
        let first = tokio::select! {
            message = incoming.next() => message,
            _ = stopped(app.shutdown.clone()) => {
                let close = CloseFrame { code: GOING_AWAY, reason: "server shutting down".into() };
                let _ = sink.send(Message::Close(Some(close))).await;
                break;
            }
        };
        let mut next = first;
        loop {
            let message = match next {
                Some(Ok(message)) => message,
                // Closed, or the client broke the protocol.
                _ => break 'socket,
            };
            let reply = match message {
                Message::Text(text) => Some(session.frame(text.as_bytes(), true)),
                Message::Binary(bytes) => Some(session.frame(&bytes, false)),
                Message::Close(_) => break 'socket,
                Message::Ping(_) | Message::Pong(_) => None,
            };
            if let Some(reply) = reply {
                if sink.feed(Message::Text(reply.into())).await.is_err() {
                    break 'socket;
                }
            }
            match incoming.next().now_or_never() {
                Some(message) => next = message,
                None => break,
            }
        }
        if sink.flush().await.is_err() {
            break;
        }
    }
}

impl Session {
    /// The reply to one message: the frame's JSON reply or a JSON error.
    fn frame(&self, payload: &[u8], text: bool) -> String {
        let start = Instant::now();
        let reply = self.reply(payload, text).unwrap_or_else(|e| {
            self.app.metrics.rejected(e.code());
            e.to_json()
        });
        self.app.metrics.ws_message(start.elapsed().as_secs_f64());
        reply
    }

    fn reply(&self, payload: &[u8], text: bool) -> Result<String, ApiError> {
        let app = &self.app;
        let _permit = app.admit()?;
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
