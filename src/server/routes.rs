//! The HTTP surface: the router, its handlers and the request-timing middleware. Frames go to
//! [`super::frame::process`], as the WebSocket's do.

use std::sync::Arc;
use std::time::Instant;

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode, Uri};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use tower_http::catch_panic::CatchPanicLayer;
use tracing::error;

use super::app::App;
use super::codec::Fields;
use super::error::ApiError;
use super::extract::{QueryOf, StreamPath};
use super::frame::{json_request, process, resolve_model, FrameBody};
use super::metrics::Transport;
use super::view::{self, Layer};
use super::wire::{FrameQuery, ModelList, ModelWire, PageQuery, StreamPage, StreamWire, ViewQuery};
use super::ws;

/// Most streams one page of `GET /v1/streams` returns.
pub const MAX_PAGE: usize = 1000;
const DEFAULT_PAGE: usize = 100;

/// Every route of `proto/openapi.yaml`; anything else is `not_found` or `method_not_allowed`.
pub fn router(app: Arc<App>) -> Router {
    Router::new()
        .route("/v1/streams/{stream}/frames", post(post_frame))
        .route("/v1/streams/{stream}/ws", get(ws::upgrade))
        .route("/v1/streams/{stream}/view.png", get(view_png))
        .route("/v1/streams/{stream}", get(get_stream).delete(delete_stream))
        .route("/v1/streams", get(list_streams))
        .route("/v1/models", get(models))
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .route_layer(axum::middleware::from_fn_with_state(app.clone(), track))
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(app.max_body))
        .layer(CatchPanicLayer::custom(|_| {
            error!("Handler panicked.");
            ApiError::Internal.into_response()
        }))
        .with_state(app)
}

/// Times every matched request, labelled by its route template.
async fn track(State(app): State<Arc<App>>, request: Request, next: Next) -> Response {
    let start = Instant::now();
    let route = request.extensions().get::<MatchedPath>().map(|p| p.as_str().to_owned());
    let method = request.method().clone();
    let response = next.run(request).await;
    let route = route.as_deref().unwrap_or("unmatched");
    let (status, seconds) = (response.status(), start.elapsed().as_secs_f64());
    app.metrics.request(route, method.as_str(), status.as_u16(), seconds);
    if status == StatusCode::INTERNAL_SERVER_ERROR {
        tracing::warn!(route, %method, status = status.as_u16(), seconds, "Request failed.");
    } else {
        tracing::trace!(route, %method, status = status.as_u16(), seconds, "Request.");
    }
    response
}

fn json(body: String) -> Response {
    ([(header::CONTENT_TYPE, HeaderValue::from_static("application/json"))], body).into_response()
}

fn to_json<T: serde::Serialize>(value: &T) -> Result<Response, ApiError> {
    serde_json::to_string(value).map(json).map_err(|_| ApiError::Internal)
}

/// The request parts of a frame, taken as results: `frame_request` checks them in its own
/// order (overload first), and every rejection is counted.
type FrameParts = (Result<StreamPath, ApiError>, Result<QueryOf<FrameQuery>, ApiError>, HeaderMap, Result<Bytes, BytesRejection>);

async fn post_frame(
    State(app): State<Arc<App>>,
    path: Result<StreamPath, ApiError>,
    query: Result<QueryOf<FrameQuery>, ApiError>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<Response, ApiError> {
    let image = headers.get(header::CONTENT_TYPE).is_some_and(|v| v.as_bytes().starts_with(b"image/"));
    let parts = (path, query, headers, body);
    let outcome = if image {
        // Decoding an image can take milliseconds: keep it off the threads serving other streams,
        // and take a turn first, so that only so many pictures are in memory at once.
        match app.decodes.clone().acquire_owned().await {
            Ok(turn) => {
                let worker = app.clone();
                tokio::task::spawn_blocking(move || {
                    let _turn = turn;
                    frame_request(&worker, parts)
                })
                .await
                .unwrap_or(Err(ApiError::Internal))
            }
            Err(_) => Err(ApiError::Internal),
        }
    } else {
        frame_request(&app, parts)
    };
    if let Err(e) = &outcome {
        app.metrics.rejected(e.code());
    }
    outcome.map(json)
}

fn frame_request(app: &App, (path, query, headers, body): FrameParts) -> Result<String, ApiError> {
    let _permit = app.admit()?;
    let StreamPath(id) = path?;
    let QueryOf(q) = query?;
    let fields = Fields::parse(q.fields.as_deref())?;
    let body = body.map_err(|e| match e {
        BytesRejection::FailedToBufferBody(_) if e.status() == StatusCode::PAYLOAD_TOO_LARGE => {
            ApiError::BodyTooLarge { limit: app.max_body }
        }
        other => ApiError::BadBody(other.body_text()),
    })?;
    let content_type = headers.get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).unwrap_or("");
    let media = content_type.split(';').next().unwrap_or("").trim().to_ascii_lowercase();
    let (model, seq, body) = match media.as_str() {
        "application/json" => {
            let request = json_request(&body)?;
            (request.model.or(q.model), request.seq.or(q.seq), FrameBody::Values(request.frame))
        }
        "application/octet-stream" => (q.model, q.seq, FrameBody::Binary(&body)),
        "image/png" | "image/jpeg" => (q.model, q.seq, FrameBody::Image(&body)),
        _ => return Err(ApiError::UnsupportedMediaType(content_type.to_string())),
    };
    let model = resolve_model(app, model.as_deref())?;
    process(app, &id, model.as_ref(), seq, body, fields, Transport::Http)
}

async fn get_stream(State(app): State<Arc<App>>, StreamPath(id): StreamPath) -> Result<Response, ApiError> {
    let summary = app.store.summary(&id).ok_or_else(|| ApiError::StreamNotFound(id.as_str().to_string()))?;
    to_json(&StreamWire::from(&summary))
}

async fn delete_stream(State(app): State<Arc<App>>, StreamPath(id): StreamPath) -> Result<Response, ApiError> {
    if app.store.delete(&id) {
        Ok(StatusCode::NO_CONTENT.into_response())
    } else {
        Err(ApiError::StreamNotFound(id.as_str().to_string()))
    }
}

async fn list_streams(State(app): State<Arc<App>>, QueryOf(q): QueryOf<PageQuery>) -> Result<Response, ApiError> {
    let limit = q.limit.unwrap_or(DEFAULT_PAGE);
    if limit == 0 || limit > MAX_PAGE {
        return Err(ApiError::BadQuery(format!("limit must be 1 to {MAX_PAGE}")));
    }
    let page = app.store.list(q.after.as_deref(), limit);
    let next = if page.len() == limit { page.last().map(|s| s.id.as_str()) } else { None };
    to_json(&StreamPage { streams: page.iter().map(StreamWire::from).collect(), next })
}

async fn view_png(
    State(app): State<Arc<App>>,
    StreamPath(id): StreamPath,
    QueryOf(q): QueryOf<ViewQuery>,
) -> Result<Response, ApiError> {
    let layer = Layer::parse(q.layer.as_deref())?;
    let last = app.store.last_frame(&id).ok_or_else(|| ApiError::StreamNotFound(id.as_str().to_string()))?;
    let png = view::render(&last, layer)
        .ok_or_else(|| ApiError::LayerUnavailable { stream: id.as_str().to_string(), layer: layer.name() })?;
    Ok(([(header::CONTENT_TYPE, HeaderValue::from_static("image/png"))], png).into_response())
}

async fn models(State(app): State<Arc<App>>) -> Result<Response, ApiError> {
    to_json(&ModelList { models: app.catalog.iter().map(|m| ModelWire::from(m.as_ref())).collect() })
}

async fn healthz() -> Response {
    json(r#"{"status":"ok"}"#.to_string())
}

async fn readyz(State(app): State<Arc<App>>) -> Result<Response, ApiError> {
    if *app.shutdown.borrow() {
        return Err(ApiError::NotReady("shutting down"));
    }
    if app.catalog.is_empty() {
        return Err(ApiError::NotReady("no models loaded"));
    }
    if !app.store.reachable() {
        return Err(ApiError::NotReady("stream store unreachable"));
    }
    if app.snapshot_failures.load(std::sync::atomic::Ordering::Relaxed) >= super::SNAPSHOT_FAILURES_NOT_READY {
        return Err(ApiError::NotReady("snapshots are failing"));
    }
    to_json(&serde_json::json!({"status": "ready", "models": app.catalog.len(), "streams": app.store.len()}))
}

async fn metrics(State(app): State<Arc<App>>) -> Response {
    let text = app.metrics.render(&app.store);
    ([(header::CONTENT_TYPE, HeaderValue::from_static("text/plain; version=0.0.4"))], text).into_response()
}

async fn not_found(uri: Uri) -> ApiError {
    ApiError::NotFound(uri.path().to_string())
}

async fn method_not_allowed() -> ApiError {
    ApiError::MethodNotAllowed
}
