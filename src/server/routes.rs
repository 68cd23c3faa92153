//! The HTTP handlers, and the frame path shared with the WebSocket.

use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, PathRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode, Uri};
use axum::response::{IntoResponse, Response};

use super::error::ApiError;
use super::metrics::Transport;
use super::view::{self, Layer};
use super::wire::{
    Fields, FrameQuery, FrameReply, FrameRequest, ModelList, ModelWire, PageQuery, StreamPage, StreamWire, ViewQuery,
};
use super::App;
use crate::dataset::{decode_image, image_to_input, DatasetError};
use crate::stream::{CatalogModel, StreamId};

/// Most streams one page of `GET /v1/streams` returns.
pub const MAX_PAGE: usize = 1000;
const DEFAULT_PAGE: usize = 100;

/// A frame as it arrived, before it is made into the model's input.
pub enum FrameBody<'a> {
    Values(Vec<f32>),
    /// Little-endian f32.
    Binary(&'a [u8]),
    /// PNG or JPEG.
    Image(&'a [u8]),
}

/// One frame of one stream, from whichever transport: resolves the model, decodes the frame,
/// steps the stream and encodes the reply. Counts the frame; callers count rejections.
pub fn process(
    app: &App,
    id: &StreamId,
    model: Option<&Arc<CatalogModel>>,
    seq: Option<u64>,
    body: FrameBody<'_>,
    fields: Fields,
    transport: Transport,
) -> Result<String, ApiError> {
    let model = match model {
        Some(m) => m.clone(),
        None => app.store.model_of(id).ok_or(ApiError::ModelRequired)?,
    };
    let shape = model.model.shape;
    let values = match body {
        FrameBody::Values(v) => v,
        FrameBody::Binary(bytes) => {
            if bytes.len() != shape.len() * 4 {
                return Err(ApiError::BinaryLength {
                    model: model.model.name.clone(),
                    expected: shape.len(),
                    bytes: bytes.len(),
                });
            }
            bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
        }
        FrameBody::Image(bytes) => {
            let img = decode_image(bytes, "request body", app.image_limits).map_err(|e| match e {
                DatasetError::ImageTooLarge { .. } => ApiError::ImageTooLarge(e.to_string()),
                _ => ApiError::BadImage(e.to_string()),
            })?;
            image_to_input(&img, shape, model.model.range)
        }
    };
    let processed = app.store.submit(id, &model, seq, &values)?;
    let reply = FrameReply { stream: id.as_str(), model: &model.model, processed: &processed, fields };
    let json = reply.to_json().map_err(|_| ApiError::Internal)?;
    if !processed.replayed {
        app.metrics.frame(&model.model.name, transport, processed.result.fault_score);
    }
    Ok(json)
}

pub fn resolve_model(app: &App, name: Option<&str>) -> Result<Option<Arc<CatalogModel>>, ApiError> {
    name.map(|n| app.catalog.get(n).cloned().ok_or_else(|| ApiError::UnknownModel(n.to_string()))).transpose()
}

pub fn stream_id(path: Result<Path<String>, PathRejection>) -> Result<StreamId, ApiError> {
    let Path(name) = path.map_err(|e| ApiError::BadPath(e.body_text()))?;
    Ok(StreamId::parse(&name)?)
}

pub fn query<T>(query: Result<Query<T>, QueryRejection>) -> Result<T, ApiError> {
    query.map(|Query(q)| q).map_err(|e| ApiError::BadQuery(e.body_text()))
}

fn json(body: String) -> Response {
    ([(header::CONTENT_TYPE, HeaderValue::from_static("application/json"))], body).into_response()
}

fn to_json<T: serde::Serialize>(value: &T) -> Result<Response, ApiError> {
    serde_json::to_string(value).map(json).map_err(|_| ApiError::Internal)
}

pub async fn post_frame(
    State(app): State<Arc<App>>,
    path: Result<Path<String>, PathRejection>,
    query_params: Result<Query<FrameQuery>, QueryRejection>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<Response, ApiError> {
    let image = headers.get(header::CONTENT_TYPE).is_some_and(|v| v.as_bytes().starts_with(b"image/"));
    let outcome = if image {
        // Decoding an image can take milliseconds: keep it off the threads serving other streams,
        // and take a turn first, so that only so many pictures are in memory at once.
        match app.decodes.clone().acquire_owned().await {
            Ok(turn) => {
                let worker = app.clone();
                tokio::task::spawn_blocking(move || {
                    let _turn = turn;
                    frame_request(&worker, path, query_params, &headers, body)
                })
                .await
                .unwrap_or(Err(ApiError::Internal))
            }
            Err(_) => Err(ApiError::Internal),
        }
    } else {
        frame_request(&app, path, query_params, &headers, body)
    };
    if let Err(e) = &outcome {
        app.metrics.rejected(e.code());
    }
    outcome.map(json)
}

fn frame_request(
    app: &App,
    path: Result<Path<String>, PathRejection>,
    query_params: Result<Query<FrameQuery>, QueryRejection>,
    headers: &HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<String, ApiError> {
    let _permit = app.inflight.try_acquire().map_err(|_| ApiError::Overloaded)?;
    let id = stream_id(path)?;
    let q = query(query_params)?;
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
            let request = FrameRequest::from_json(&body).map_err(|e| ApiError::MalformedJson(e.to_string()))?;
            (request.model.or(q.model), request.seq.or(q.seq), FrameBody::Values(request.frame))
        }
        "application/octet-stream" => (q.model, q.seq, FrameBody::Binary(&body)),
        "image/png" | "image/jpeg" => (q.model, q.seq, FrameBody::Image(&body)),
        _ => return Err(ApiError::UnsupportedMediaType(content_type.to_string())),
    };
    let model = resolve_model(app, model.as_deref())?;
    process(app, &id, model.as_ref(), seq, body, fields, Transport::Http)
}

pub async fn get_stream(State(app): State<Arc<App>>, path: Result<Path<String>, PathRejection>) -> Result<Response, ApiError> {
    let id = stream_id(path)?;
    let summary = app.store.summary(&id).ok_or_else(|| ApiError::StreamNotFound(id.as_str().to_string()))?;
    to_json(&StreamWire::from(&summary))
}

pub async fn delete_stream(State(app): State<Arc<App>>, path: Result<Path<String>, PathRejection>) -> Result<Response, ApiError> {
    let id = stream_id(path)?;
    if app.store.delete(&id) {
        Ok(StatusCode::NO_CONTENT.into_response())
    } else {
        Err(ApiError::StreamNotFound(id.as_str().to_string()))
    }
}

pub async fn list_streams(
    State(app): State<Arc<App>>,
    query_params: Result<Query<PageQuery>, QueryRejection>,
) -> Result<Response, ApiError> {
    let q = query(query_params)?;
    let limit = q.limit.unwrap_or(DEFAULT_PAGE);
    if limit == 0 || limit > MAX_PAGE {
        return Err(ApiError::BadQuery(format!("limit must be 1 to {MAX_PAGE}")));
    }
    let page = app.store.list(q.after.as_deref(), limit);
    let next = if page.len() == limit { page.last().map(|s| s.id.as_str()) } else { None };
    to_json(&StreamPage { streams: page.iter().map(StreamWire::from).collect(), next })
}

pub async fn view(
    State(app): State<Arc<App>>,
    path: Result<Path<String>, PathRejection>,
    query_params: Result<Query<ViewQuery>, QueryRejection>,
) -> Result<Response, ApiError> {
    let id = stream_id(path)?;
    let layer = Layer::parse(query(query_params)?.layer.as_deref())?;
    let last = app.store.last_frame(&id).ok_or_else(|| ApiError::StreamNotFound(id.as_str().to_string()))?;
    let png = view::render(&last, layer)
        .ok_or_else(|| ApiError::LayerUnavailable { stream: id.as_str().to_string(), layer: layer.name() })?;
    Ok(([(header::CONTENT_TYPE, HeaderValue::from_static("image/png"))], png).into_response())
}

pub async fn models(State(app): State<Arc<App>>) -> Result<Response, ApiError> {
    to_json(&ModelList { models: app.catalog.iter().map(|m| ModelWire::from(m.as_ref())).collect() })
}

pub async fn healthz() -> Response {
    json(r#"{"status":"ok"}"#.to_string())
}

pub async fn readyz(State(app): State<Arc<App>>) -> Result<Response, ApiError> {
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

pub async fn metrics(State(app): State<Arc<App>>) -> Response {
    let text = app.metrics.render(&app.store);
    ([(header::CONTENT_TYPE, HeaderValue::from_static("text/plain; version=0.0.4"))], text).into_response()
}

pub async fn not_found(uri: Uri) -> ApiError {
    ApiError::NotFound(uri.path().to_string())
}

pub async fn method_not_allowed() -> ApiError {
    ApiError::MethodNotAllowed
}
