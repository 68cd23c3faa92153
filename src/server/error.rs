//! The one error type of the HTTP and WebSocket edge: each case has a stable `code` that
//! clients can match on, an HTTP status, and a message for people.

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};

use super::wire::ErrorBody;
use crate::auth::AuthError;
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
    #[error("the server holds as many connections as it may; retry after {RETRY_AFTER_SECONDS} s")]
    TooManyConnections,
    #[error("this token's frame rate is used up; retry after {seconds} s")]
    RateLimited { seconds: u32 },
    /// A missing or unknown token, or a missing scope. (A stream outside the token's prefix is
    /// answered as [`ApiError::StreamNotFound`].)
    #[error(transparent)]
    Auth(AuthError),
    #[error("requests from origin {0:?} are not allowed (--allowed-origins)")]
    OriginNotAllowed(String),
    #[error("host {0:?} is not served here (--allowed-hosts)")]
    HostNotAllowed(String),
    #[error("the body did not arrive within {seconds} s")]
    BodyTimeout { seconds: f64 },
    #[error("malformed request line or headers")]
    BadRequest,
    #[error("the request line is longer than 65534 bytes")]
    UriTooLong,
    #[error("the request headers are too large")]
    HeadersTooLarge,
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
            ApiError::BodyTooLarge { .. } => "body_too_large",
            ApiError::BadBody(_) => "bad_body",
            ApiError::StreamNotFound(_) => "stream_not_found",
            ApiError::LayerUnavailable { .. } => "layer_unavailable",
            ApiError::NotFound(_) => "not_found",
            ApiError::MethodNotAllowed => "method_not_allowed",
            ApiError::NotWebSocket => "not_websocket",
            ApiError::Overloaded => "overloaded",
            ApiError::TooManyConnections => "too_many_connections",
            ApiError::RateLimited { .. } => "rate_limited",
            ApiError::Auth(AuthError::Missing | AuthError::Invalid) => "unauthorized",
            ApiError::Auth(AuthError::Forbidden(_)) => "forbidden",
            // Only reached if a caller forgot to answer it as a missing stream.
            ApiError::Auth(AuthError::Hidden) => "stream_not_found",
            ApiError::OriginNotAllowed(_) => "origin_not_allowed",
            ApiError::HostNotAllowed(_) => "host_not_allowed",
            ApiError::BodyTimeout { .. } => "body_timeout",
            ApiError::BadRequest => "bad_request",
            ApiError::UriTooLong => "uri_too_long",
            ApiError::HeadersTooLarge => "headers_too_large",
            ApiError::NotReady(_) => "not_ready",
            ApiError::Internal => "internal",
        }
    }

    pub fn status(&self) -> StatusCode {
        match self.code() {
            "model_conflict" | "stale_seq" => StatusCode::CONFLICT,
            "unknown_model" | "stream_not_found" | "layer_unavailable" | "not_found" => StatusCode::NOT_FOUND,
            "unsupported_media_type" => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "body_too_large" => StatusCode::PAYLOAD_TOO_LARGE,
            "method_not_allowed" => StatusCode::METHOD_NOT_ALLOWED,
            "overloaded" | "not_ready" | "too_many_connections" => StatusCode::SERVICE_UNAVAILABLE,
            "unauthorized" => StatusCode::UNAUTHORIZED,
            "forbidden" | "origin_not_allowed" | "host_not_allowed" => StatusCode::FORBIDDEN,
            "rate_limited" => StatusCode::TOO_MANY_REQUESTS,
            "body_timeout" => StatusCode::REQUEST_TIMEOUT,
            "uri_too_long" => StatusCode::URI_TOO_LONG,
            "headers_too_large" => StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE,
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

/// The `code` of an error reply, as a response extension.
#[derive(Clone, Copy, Debug)]
pub struct ErrorCode(pub &'static str);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        let mut response =
            (status, [(header::CONTENT_TYPE, HeaderValue::from_static("application/json"))], self.to_json()).into_response();
        let headers = response.headers_mut();
        match &self {
            ApiError::RateLimited { seconds } => {
                headers.insert(header::RETRY_AFTER, HeaderValue::from(*seconds));
            }
            _ if status == StatusCode::SERVICE_UNAVAILABLE => {
                headers.insert(header::RETRY_AFTER, HeaderValue::from(RETRY_AFTER_SECONDS));
            }
            ApiError::Auth(AuthError::Missing) => {
                headers.insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
            }
            ApiError::Auth(AuthError::Invalid) => {
                headers.insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer error=\"invalid_token\""));
            }
            ApiError::Auth(AuthError::Forbidden(_)) => {
                headers.insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer error=\"insufficient_scope\""));
            }
            _ => {}
        }
        // The code, for the access log (see `access`).
        response.extensions_mut().insert(ErrorCode(self.code()));
        response
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::auth::Scope;

    /// One of every case; the match makes a new case a compile error here until it is added.
    fn every_case() -> Vec<ApiError> {
        let all = vec![
            ApiError::Stream(StreamError::BadId { len: 0 }),
            ApiError::Stream(StreamError::ModelConflict { bound: "a".into(), requested: "b".into() }),
            ApiError::Stream(StreamError::StaleSeq { seq: 1, last: 2 }),
            ApiError::Stream(StreamError::Frame(FrameError::Length { model: "m".into(), expected: 1, got: 2 })),
            ApiError::Stream(StreamError::Frame(FrameError::NotFinite { index: 0 })),
            ApiError::Stream(StreamError::Busy),
            ApiError::UnknownModel("m".into()),
            ApiError::ModelRequired,
            ApiError::BinaryLength { model: "m".into(), expected: 1, bytes: 2 },
            ApiError::MalformedJson("x".into()),
            ApiError::BadQuery("x".into()),
            ApiError::BadPath("x".into()),
            ApiError::UnsupportedMediaType("x".into()),
            ApiError::BadImage("x".into()),
            ApiError::BodyTooLarge { limit: 1 },
            ApiError::BadBody("x".into()),
            ApiError::StreamNotFound("s".into()),
            ApiError::LayerUnavailable { stream: "s".into(), layer: "input" },
            ApiError::NotFound("/x".into()),
            ApiError::MethodNotAllowed,
            ApiError::NotWebSocket,
            ApiError::Overloaded,
            ApiError::TooManyConnections,
            ApiError::RateLimited { seconds: 1 },
            ApiError::Auth(AuthError::Missing),
            ApiError::Auth(AuthError::Invalid),
            ApiError::Auth(AuthError::Forbidden(Scope::Admin)),
            ApiError::OriginNotAllowed("o".into()),
            ApiError::HostNotAllowed("h".into()),
            ApiError::BodyTimeout { seconds: 1.0 },
            ApiError::BadRequest,
            ApiError::UriTooLong,
            ApiError::HeadersTooLarge,
            ApiError::NotReady("x"),
            ApiError::Internal,
        ];
        for e in &all {
            match e {
                ApiError::Stream(
                    StreamError::BadId { .. }
                    | StreamError::ModelConflict { .. }
                    | StreamError::StaleSeq { .. }
                    | StreamError::Frame(FrameError::Length { .. } | FrameError::NotFinite { .. })
                    | StreamError::Busy,
                )
                | ApiError::UnknownModel(_)
                | ApiError::ModelRequired
                | ApiError::BinaryLength { .. }
                | ApiError::MalformedJson(_)
                | ApiError::BadQuery(_)
                | ApiError::BadPath(_)
                | ApiError::UnsupportedMediaType(_)
                | ApiError::BadImage(_)
                | ApiError::BodyTooLarge { .. }
                | ApiError::BadBody(_)
                | ApiError::StreamNotFound(_)
                | ApiError::LayerUnavailable { .. }
                | ApiError::NotFound(_)
                | ApiError::MethodNotAllowed
                | ApiError::NotWebSocket
                | ApiError::Overloaded
                | ApiError::TooManyConnections
                | ApiError::RateLimited { .. }
                | ApiError::Auth(AuthError::Missing | AuthError::Invalid | AuthError::Forbidden(_) | AuthError::Hidden)
                | ApiError::OriginNotAllowed(_)
                | ApiError::HostNotAllowed(_)
                | ApiError::BodyTimeout { .. }
                | ApiError::BadRequest
                | ApiError::UriTooLong
                | ApiError::HeadersTooLarge
                | ApiError::NotReady(_)
                | ApiError::Internal => {}
            }
        }
        all
    }

    #[test]
    fn every_error_code_is_in_the_openapi_file() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/proto/openapi.yaml");
        let spec: serde_yaml::Value = serde_yaml::from_str(&std::fs::read_to_string(path).expect("openapi.yaml")).expect("YAML");
        let documented: Vec<&str> = spec["components"]["schemas"]["Error"]["properties"]["error"]["properties"]["code"]["enum"]
            .as_sequence()
            .expect("the code enum")
            .iter()
            .filter_map(serde_yaml::Value::as_str)
            .collect();
        for e in every_case() {
            assert!(documented.contains(&e.code()), "{} ({}) is not in openapi.yaml", e.code(), e.status());
        }
    }

    #[test]
    fn shedding_and_auth_replies_carry_their_headers() {
        let header = |e: ApiError, name: header::HeaderName| {
            e.into_response().headers().get(name).and_then(|v| v.to_str().ok()).map(str::to_string)
        };
        assert_eq!(header(ApiError::Overloaded, header::RETRY_AFTER).as_deref(), Some("1"));
        assert_eq!(header(ApiError::RateLimited { seconds: 3 }, header::RETRY_AFTER).as_deref(), Some("3"));
        assert_eq!(header(ApiError::Auth(AuthError::Missing), header::WWW_AUTHENTICATE).as_deref(), Some("Bearer"));
        assert_eq!(ApiError::Auth(AuthError::Forbidden(Scope::Read)).status(), StatusCode::FORBIDDEN);
    }
}
