//! The HTTP surface: the routers (data and admin), their handlers and the request-timing
//! middleware, which also writes the access log. Frames go to [`super::frame::process`] on the
//! step pool, as the WebSocket's do.

use std::sync::Arc;
use std::time::Instant;

use axum::body::{Body, Bytes};
use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode, Uri};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Extension, Router};
use tower_http::catch_panic::CatchPanicLayer;
use tracing::error;

use super::access::{self, WS_ROUTE};
use super::access_log::{self, Line};
use super::app::App;
use super::codec::Fields;
use super::error::{ApiError, ErrorCode};
use super::events::{self, Removal};
use super::extract::{QueryOf, StreamPath};
use super::frame::{json_request, process, resolve_model, FrameBody};
use super::listen::{read_body, Peer};
use super::metrics::Transport;
use super::oip;
use super::page;
use super::view::{self, Layer};
use super::wire::{FrameQuery, ModelList, ModelWire, PageQuery, StreamPage, StreamWire, ViewQuery};
use super::ws;
use crate::auth::Principal;

/// Most streams one page of `GET /v1/streams` returns.
pub const MAX_PAGE: usize = 1000;
const DEFAULT_PAGE: usize = 100;

/// Every route of `proto/openapi.yaml` (the native API and the Open Inference Protocol's), on
/// the data listener, behind `access::admit` (Host, Origin, token and scope); anything else is
/// `not_found` or `method_not_allowed`.
pub fn router(app: Arc<App>) -> Router {
    let routes = Router::new()
        .route("/v1/streams/{stream}/frames", post(post_frame))
        .route(WS_ROUTE, get(ws::upgrade))
        .route("/v1/streams/{stream}/view.png", get(view_png))
        .route("/v1/streams/{stream}", get(get_stream).delete(delete_stream))
        .route("/v1/streams", get(list_streams))
        .route("/v1/models", get(models))
        .route("/v1/streams/{stream}/events", get(events::stream_events))
        .route("/v1/events", get(events::overview_events))
        .merge(page::routes())
        .merge(health_routes())
        .route_layer(axum::middleware::from_fn_with_state(app.access.clone(), access::admit))
        // The Open Inference Protocol's routes: their own access layer and error shape.
        .merge(oip::router(&app));
    finish(routes, app)
}

/// `/healthz`, `/readyz` and `/metrics` alone, for the admin listener: no token needed, so the
/// probes and the scraper answer however busy or locked down the data port is.
pub fn admin_router(app: Arc<App>) -> Router {
    finish(health_routes().route_layer(axum::middleware::from_fn(remember_route)), app)
}

fn health_routes() -> Router<Arc<App>> {
    Router::new().route("/healthz", get(healthz)).route("/readyz", get(readyz)).route("/metrics", get(metrics))
}

/// The matched route, on the response, for `track` (the data listener's `access::admit` does
/// this there).
async fn remember_route(request: Request, next: Next) -> Response {
    let matched = request.extensions().get::<MatchedPath>().cloned();
    let mut response = next.run(request).await;
    if let Some(m) = matched {
        response.extensions_mut().insert(m);
    }
    response
}

fn finish(routes: Router<Arc<App>>, app: Arc<App>) -> Router {
    routes
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(app.max_body))
        .layer(CatchPanicLayer::custom(|_| {
            error!("Handler panicked.");
            ApiError::Internal.into_response()
        }))
        .layer(axum::middleware::from_fn_with_state(app.clone(), track))
        .with_state(app)
}

/// Times every request, labelled by its route template (`unmatched` for none), and writes its
/// access-log line. Around everything, so refusals by `access::admit` and the fallbacks count.
async fn track(State(app): State<Arc<App>>, request: Request, next: Next) -> Response {
    let start = Instant::now();
    let method = request.method().clone();
    let peer = request.extensions().get::<Peer>().map(|p| p.0);
    // A cheap clone (shared bytes), for the stream name of the log line.
    let uri = request.uri().clone();
    let response = next.run(request).await;
    let seconds = start.elapsed().as_secs_f64();
    let route = response.extensions().get::<MatchedPath>().map_or("unmatched", |p| p.as_str());
    let status = response.status().as_u16();
    app.metrics.request(route, method.as_str(), status, seconds);
    let line = Line {
        route,
        method: method.as_str(),
        stream: access_log::stream_of(uri.path()),
        peer,
        principal: response.extensions().get::<Principal>().map(Principal::name),
        status,
        code: response.extensions().get::<ErrorCode>().map(|c| c.0),
        ms: seconds * 1000.0,
    };
    access_log::write(&app.log_throttle, &line);
    response
}

fn json(body: String) -> Response {
    ([(header::CONTENT_TYPE, HeaderValue::from_static("application/json"))], body).into_response()
}

fn to_json<T: serde::Serialize>(value: &T) -> Result<Response, ApiError> {
    serde_json::to_string(value).map(json).map_err(|_| ApiError::Internal)
}

/// The request parts of a frame, taken as results: `frame_request` checks them in its own
/// order, and every rejection is counted.
type FrameParts = (Result<StreamPath, ApiError>, Result<QueryOf<FrameQuery>, ApiError>, HeaderMap, Bytes);

async fn post_frame(
    State(app): State<Arc<App>>,
    principal: Option<Extension<Principal>>,
    peer: Option<Extension<Peer>>,
    path: Result<StreamPath, ApiError>,
    query: Result<QueryOf<FrameQuery>, ApiError>,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, ApiError> {
    let outcome = async {
        if let Some(Extension(principal)) = &principal {
            app.access.admit_frame(principal, peer.map(|Extension(p)| p.0.ip()))?;
        }
        let body = read_body(body, app.max_body, app.body_timeout).await?;
        // An image takes a turn first, so that only so many pictures are in memory at once.
        let image = headers.get(header::CONTENT_TYPE).is_some_and(|v| v.as_bytes().starts_with(b"image/"));
        let turn = match image {
            true => Some(app.decodes.clone().acquire_owned().await.map_err(|_| ApiError::Internal)?),
            false => None,
        };
        // Decoding, stepping and encoding run on the step pool; a full queue is a 503 now.
        let worker = app.clone();
        let parts = (path, query, headers, body);
        let job = app
            .pool
            .try_run(move || {
                let _turn = turn;
                frame_request(&worker, parts)
            })
            .map_err(|_| ApiError::Overloaded)?;
        job.await.unwrap_or(Err(ApiError::Internal))
    }
    .await;
    if let Err(e) = &outcome {
        app.metrics.rejected(e.code());
    }
    outcome.map(json)
}

fn frame_request(app: &App, (path, query, headers, body): FrameParts) -> Result<String, ApiError> {
    let StreamPath(id) = path?;
    let QueryOf(q) = query?;
    let fields = Fields::parse(q.fields.as_deref())?;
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
    let summary = app.store.summary(&id).await?.ok_or_else(|| ApiError::StreamNotFound(id.as_str().to_string()))?;
    to_json(&StreamWire::from(&summary))
}

async fn delete_stream(State(app): State<Arc<App>>, StreamPath(id): StreamPath) -> Result<Response, ApiError> {
    if app.store.delete(&id).await? {
        app.events.removed(&id, Removal::Deleted);
        Ok(StatusCode::NO_CONTENT.into_response())
    } else {
        Err(ApiError::StreamNotFound(id.as_str().to_string()))
    }
}

async fn list_streams(
    State(app): State<Arc<App>>,
    principal: Option<Extension<Principal>>,
    QueryOf(q): QueryOf<PageQuery>,
) -> Result<Response, ApiError> {
    let limit = q.limit.unwrap_or(DEFAULT_PAGE);
    if limit == 0 || limit > MAX_PAGE {
        return Err(ApiError::BadQuery(format!("limit must be 1 to {MAX_PAGE}")));
    }
    // A token bound to a prefix lists only its own streams: the asked prefix within it.
    let bound = principal.as_ref().and_then(|Extension(p)| p.prefix());
    let prefix = match (bound, q.prefix.as_deref()) {
        (Some(b), Some(asked)) if !asked.starts_with(b) && !b.starts_with(asked) => {
            return to_json(&StreamPage { streams: Vec::new(), next: None })
        }
        (Some(b), Some(asked)) => Some(if asked.len() > b.len() { asked } else { b }),
        (bound, asked) => asked.or(bound),
    };
    let (page, next) = app.store.list(q.after.as_deref(), prefix, limit).await?;
    to_json(&StreamPage { streams: page.iter().map(StreamWire::from).collect(), next: next.as_deref() })
}

async fn view_png(
    State(app): State<Arc<App>>,
    StreamPath(id): StreamPath,
    QueryOf(q): QueryOf<ViewQuery>,
) -> Result<Response, ApiError> {
    let layer = Layer::parse(q.layer.as_deref())?;
    let scale = view::scale(q.scale)?;
    let last = app.store.last_frame(&id, &app.catalog).await?.ok_or_else(|| ApiError::StreamNotFound(id.as_str().to_string()))?;
    let png = view::render(&last, layer, scale)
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
    app.ready().await?;
    to_json(&serde_json::json!({"status": "ready", "models": app.catalog.len(), "streams": app.store.len()}))
}

async fn metrics(State(app): State<Arc<App>>) -> Response {
    let text = app.metrics.render(&app.store, app.pool.queued());
    ([(header::CONTENT_TYPE, HeaderValue::from_static("text/plain; version=0.0.4"))], text).into_response()
}

async fn not_found(uri: Uri) -> ApiError {
    ApiError::NotFound(uri.path().to_string())
}

async fn method_not_allowed() -> ApiError {
    ApiError::MethodNotAllowed
}
