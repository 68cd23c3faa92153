//! The one error type of the HTTP and WebSocket edge: each case has a stable `code` that
//! clients can match on, an HTTP status, and a message for people.

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};

use super::wire::ErrorBody;
use crate::filter::FrameError;
use crate::stream::StreamError;

/// Seconds a client is asked to wait after a 503.
pub const RETRY_AFTER_SECONDS: u32 = 1;

#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error(transparent)]
    Stream(#[from] StreamError),
    #[error("unknown model {0:?} (GET /v1/models lists them)")]
    UnknownModel(String),
    #[error("name a model (\"model\" in the JSON body or ?model=) for a stream's first frame")]
    ModelRequired,
    #[error("{model} expects {expected} little-endian f32 values ({} bytes), got {bytes} bytes", expected * 4)]
    BinaryLength { model: String, expected: usize, bytes: usize },
    #[error("malformed JSON: {0}")]
    MalformedJson(String),
    #[error("bad query: {0}")]
    BadQuery(String),
    #[error("bad path: {0}")]
    BadPath(String),
    #[error("unsupported content type {0:?}; send application/json, application/octet-stream, image/png or image/jpeg")]
    UnsupportedMediaType(String),
    #[error("{0}")]
    BadImage(String),
    #[error("{0}")]
    ImageTooLarge(String),
    #[error("body is larger than the limit of {limit} bytes")]
    BodyTooLarge { limit: usize },
    #[error("cannot read the body: {0}")]
    BadBody(String),
    #[error("no stream {0:?}")]
    StreamNotFound(String),
    #[error("stream {stream:?} has no {layer} map for its last frame")]
    LayerUnavailable { stream: String, layer: &'static str },
    #[error("no route for {0}")]
    NotFound(String),
    #[error("method not allowed on this route")]
    MethodNotAllowed,
    #[error("this route needs a WebSocket upgrade request")]
    NotWebSocket,
    #[error("the server is busy; retry after {RETRY_AFTER_SECONDS} s")]
    Overloaded,
    #[error("the server is not ready: {0}")]
    NotReady(&'static str),
    #[error("internal error")]
    Internal,
}

impl ApiError {
    /// The stable, machine-readable name of the case.
    pub fn code(&self) -> &'static str {
        match self {
            ApiError::Stream(e) => match e {
                StreamError::BadId { .. } => "bad_stream_name",
                StreamError::ModelConflict { .. } => "model_conflict",
                StreamError::StaleSeq { .. } => "stale_seq",
                StreamError::Frame(FrameError::Length { .. }) => "shape_mismatch",
                StreamError::Frame(FrameError::NotFinite { .. }) => "not_finite",
                StreamError::Busy => "overloaded",
            },
            ApiError::UnknownModel(_) => "unknown_model",
            ApiError::ModelRequired => "model_required",
            ApiError::BinaryLength { .. } => "shape_mismatch",
            ApiError::MalformedJson(_) => "malformed_json",
            ApiError::BadQuery(_) => "bad_query",
            ApiError::BadPath(_) => "bad_path",
            ApiError::UnsupportedMediaType(_) => "unsupported_media_type",
            ApiError::BadImage(_) => "bad_image",
            ApiError::ImageTooLarge(_) => "image_too_large",
            ApiError::BodyTooLarge { .. } => "body_too_large",
            ApiError::BadBody(_) => "bad_body",
            ApiError::StreamNotFound(_) => "stream_not_found",
            ApiError::LayerUnavailable { .. } => "layer_unavailable",
            ApiError::NotFound(_) => "not_found",
            ApiError::MethodNotAllowed => "method_not_allowed",
            ApiError::NotWebSocket => "not_websocket",
            ApiError::Overloaded => "overloaded",
            ApiError::NotReady(_) => "not_ready",
            ApiError::Internal => "internal",
        }
    }

    pub fn status(&self) -> StatusCode {
        match self.code() {
            "model_conflict" | "stale_seq" => StatusCode::CONFLICT,
            "unknown_model" | "stream_not_found" | "layer_unavailable" | "not_found" => StatusCode::NOT_FOUND,
            "unsupported_media_type" => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "body_too_large" | "image_too_large" => StatusCode::PAYLOAD_TOO_LARGE,
            "method_not_allowed" => StatusCode::METHOD_NOT_ALLOWED,
            "overloaded" | "not_ready" => StatusCode::SERVICE_UNAVAILABLE,
            "internal" => StatusCode::INTERNAL_SERVER_ERROR,
            _ => StatusCode::BAD_REQUEST,
        }
    }

    /// The JSON body, also sent as a WebSocket message.
    pub fn to_json(&self) -> String {
        let message = self.to_string();
        serde_json::to_string(&ErrorBody::new(self.code(), &message))
            .unwrap_or_else(|_| r#"{"error":{"code":"internal","message":"internal error"}}"#.to_string())
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        let mut response =
            (status, [(header::CONTENT_TYPE, HeaderValue::from_static("application/json"))], self.to_json()).into_response();
        if status == StatusCode::SERVICE_UNAVAILABLE {
            response.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(RETRY_AFTER_SECONDS));
        }
        response
    }
}
