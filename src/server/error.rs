//! The one error type of the HTTP and WebSocket edge: each case has a stable `code` that
//! clients can match on, an HTTP status, and a message for people.

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};

use super::codec::UnknownField;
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
    /// An Open Inference Protocol request whose tensors or parameters are not what the model
    /// takes (its datatype, its data, an unknown output).
    #[error("{0}")]
    BadTensor(String),
    /// An Open Inference Protocol input of another shape than the model's.
    #[error("{0}")]
    TensorShape(String),
    #[error("bad query: {0}")]
    BadQuery(String),
    #[error("bad query: {0}")]
    UnknownField(#[from] UnknownField),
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
    /// The stable, machine-readable name of the case (the `code` enum of `proto/openapi.yaml`)
    /// and its HTTP status, side by side so that neither can be added without the other.
    fn code_and_status(&self) -> (&'static str, StatusCode) {
        use StatusCode as S;
        match self {
            ApiError::Stream(StreamError::BadId { .. }) => ("bad_stream_name", S::BAD_REQUEST),
            ApiError::Stream(StreamError::ModelConflict { .. }) => ("model_conflict", S::CONFLICT),
            ApiError::Stream(StreamError::StaleSeq { .. }) => ("stale_seq", S::CONFLICT),
            ApiError::Stream(StreamError::SeqReused { .. }) => ("seq_reused", S::CONFLICT),
            ApiError::Stream(StreamError::NotFiniteResult { .. }) => ("not_finite_result", S::UNPROCESSABLE_ENTITY),
            ApiError::Stream(StreamError::Frame(FrameError::Length { .. })) => ("shape_mismatch", S::BAD_REQUEST),
            ApiError::Stream(StreamError::Frame(FrameError::NotFinite { .. })) => ("not_finite", S::BAD_REQUEST),
            ApiError::Stream(StreamError::Busy | StreamError::Contended) => ("overloaded", S::SERVICE_UNAVAILABLE),
            ApiError::Stream(StreamError::ModelMismatch { .. }) => ("model_mismatch", S::CONFLICT),
            ApiError::Stream(StreamError::ModelRequired) => ("model_required", S::BAD_REQUEST),
            ApiError::Stream(StreamError::StateUnavailable(_)) => ("state_unavailable", S::SERVICE_UNAVAILABLE),
            ApiError::Stream(StreamError::BadCursor(_)) => ("bad_query", S::BAD_REQUEST),
            ApiError::UnknownModel(_) => ("unknown_model", S::NOT_FOUND),
            ApiError::ModelRequired => ("model_required", S::BAD_REQUEST),
            ApiError::BinaryLength { .. } => ("shape_mismatch", S::BAD_REQUEST),
            ApiError::MalformedJson(_) => ("malformed_json", S::BAD_REQUEST),
            ApiError::BadTensor(_) => ("bad_tensor", S::BAD_REQUEST),
            ApiError::TensorShape(_) => ("shape_mismatch", S::BAD_REQUEST),
            ApiError::BadQuery(_) | ApiError::UnknownField(_) => ("bad_query", S::BAD_REQUEST),
            ApiError::BadPath(_) => ("bad_path", S::BAD_REQUEST),
            ApiError::UnsupportedMediaType(_) => ("unsupported_media_type", S::UNSUPPORTED_MEDIA_TYPE),
            ApiError::BadImage(_) => ("bad_image", S::BAD_REQUEST),
            ApiError::ImageTooLarge(_) => ("image_too_large", S::PAYLOAD_TOO_LARGE),
            ApiError::BodyTooLarge { .. } => ("body_too_large", S::PAYLOAD_TOO_LARGE),
            ApiError::BadBody(_) => ("bad_body", S::BAD_REQUEST),
            ApiError::StreamNotFound(_) => ("stream_not_found", S::NOT_FOUND),
            ApiError::LayerUnavailable { .. } => ("layer_unavailable", S::NOT_FOUND),
            ApiError::NotFound(_) => ("not_found", S::NOT_FOUND),
            ApiError::MethodNotAllowed => ("method_not_allowed", S::METHOD_NOT_ALLOWED),
            ApiError::NotWebSocket => ("not_websocket", S::BAD_REQUEST),
            ApiError::Overloaded => ("overloaded", S::SERVICE_UNAVAILABLE),
            ApiError::TooManyConnections => ("too_many_connections", S::SERVICE_UNAVAILABLE),
            ApiError::RateLimited { .. } => ("rate_limited", S::TOO_MANY_REQUESTS),
            ApiError::Auth(AuthError::Missing | AuthError::Invalid) => ("unauthorized", S::UNAUTHORIZED),
            ApiError::Auth(AuthError::Forbidden(_)) => ("forbidden", S::FORBIDDEN),
            // Only reached if a caller forgot to answer it as a missing stream.
            ApiError::Auth(AuthError::Hidden) => ("stream_not_found", S::NOT_FOUND),
            ApiError::OriginNotAllowed(_) => ("origin_not_allowed", S::FORBIDDEN),
            ApiError::HostNotAllowed(_) => ("host_not_allowed", S::FORBIDDEN),
            ApiError::BodyTimeout { .. } => ("body_timeout", S::REQUEST_TIMEOUT),
            ApiError::BadRequest => ("bad_request", S::BAD_REQUEST),
            ApiError::UriTooLong => ("uri_too_long", S::URI_TOO_LONG),
            ApiError::HeadersTooLarge => ("headers_too_large", S::REQUEST_HEADER_FIELDS_TOO_LARGE),
            ApiError::NotReady(_) => ("not_ready", S::SERVICE_UNAVAILABLE),
            ApiError::Internal => ("internal", S::INTERNAL_SERVER_ERROR),
        }
    }

    /// The stable, machine-readable name of the case.
    pub fn code(&self) -> &'static str {
        self.code_and_status().0
    }

    pub fn status(&self) -> StatusCode {
        self.code_and_status().1
    }

    /// The status of the case on the Open Inference Protocol's gRPC service, from its HTTP
    /// status (so the two transports refuse alike).
    pub fn grpc_code(&self) -> tonic::Code {
        use tonic::Code as C;
        match self.status().as_u16() {
            400 | 413 | 414 | 415 | 422 | 431 => C::InvalidArgument,
            401 => C::Unauthenticated,
            403 => C::PermissionDenied,
            404 => C::NotFound,
            405 => C::Unimplemented,
            408 => C::DeadlineExceeded,
            409 => C::FailedPrecondition,
            429 => C::ResourceExhausted,
            503 => C::Unavailable,
            _ => C::Internal,
        }
    }

    /// The HTTP status a gRPC call's code is counted and logged as, beside the HTTP routes':
    /// the inverse of [`ApiError::grpc_code`] (so a refusal has its native status), and for the
    /// codes only gRPC itself gives, the usual HTTP mapping (a cancelled call is nginx's 499).
    pub fn http_status_of(code: tonic::Code) -> u16 {
        use tonic::Code as C;
        match code {
            C::Ok => 200,
            C::InvalidArgument | C::OutOfRange => 400,
            C::Unauthenticated => 401,
            C::PermissionDenied => 403,
            C::NotFound => 404,
            C::Unimplemented => 405,
            C::DeadlineExceeded => 408,
            C::FailedPrecondition | C::AlreadyExists | C::Aborted => 409,
            C::ResourceExhausted => 429,
            C::Cancelled => 499,
            C::Unavailable => 503,
            C::Unknown | C::Internal | C::DataLoss => 500,
        }
    }

    /// The Open Inference Protocol's error body, `{"error": MESSAGE}`.
    pub fn to_oip_json(&self) -> String {
        serde_json::json!({ "error": self.to_string() }).to_string()
    }

    /// The JSON body, also sent as a WebSocket message.
    pub fn to_json(&self) -> String {
        let message = self.to_string();
        serde_json::to_string(&ErrorBody::new(self.code(), &message))
            .unwrap_or_else(|_| r#"{"error":{"code":"internal","message":"internal error"}}"#.to_string())
    }
}

/// The `code` of an error reply, as a response extension (for the access log).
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
        response.extensions_mut().insert(ErrorCode(self.code()));
        response
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;

    use super::*;
    use crate::auth::Scope;

    /// One of each case.
    fn cases() -> Vec<ApiError> {
        let stream = |e: StreamError| ApiError::Stream(e);
        vec![
            stream(StreamError::BadId { len: 0 }),
            stream(StreamError::ModelConflict { bound: "a".into(), requested: "b".into() }),
            stream(StreamError::StaleSeq { seq: 1, last: 2 }),
            stream(StreamError::SeqReused { seq: 1 }),
            stream(StreamError::NotFiniteResult { part: "output", model: "m".into(), low: 0.0, high: 1.0 }),
            stream(StreamError::Frame(FrameError::Length { model: "m".into(), expected: 2, got: 1 })),
            stream(StreamError::Frame(FrameError::NotFinite { index: 0 })),
            stream(StreamError::Busy),
            stream(StreamError::Contended),
            stream(StreamError::ModelMismatch { model: "m".into(), held: "1".into(), bound: "2".into() }),
            stream(StreamError::ModelRequired),
            stream(StreamError::StateUnavailable("x".into())),
            stream(StreamError::BadCursor("x".into())),
            ApiError::UnknownModel("m".into()),
            ApiError::ModelRequired,
            ApiError::BinaryLength { model: "m".into(), expected: 2, bytes: 1 },
            ApiError::MalformedJson("x".into()),
            ApiError::BadTensor("x".into()),
            ApiError::TensorShape("x".into()),
            ApiError::BadQuery("x".into()),
            ApiError::UnknownField(UnknownField("x".into())),
            ApiError::BadPath("x".into()),
            ApiError::UnsupportedMediaType("x".into()),
            ApiError::BadImage("x".into()),
            ApiError::ImageTooLarge("x".into()),
            ApiError::BodyTooLarge { limit: 1 },
            ApiError::BadBody("x".into()),
            ApiError::StreamNotFound("s".into()),
            ApiError::LayerUnavailable { stream: "s".into(), layer: "input" },
            ApiError::NotFound("/x".into()),
            ApiError::MethodNotAllowed,
            ApiError::NotWebSocket,
            ApiError::Overloaded,
            ApiError::TooManyConnections,
            ApiError::RateLimited { seconds: 3 },
            ApiError::Auth(AuthError::Missing),
            ApiError::Auth(AuthError::Invalid),
            ApiError::Auth(AuthError::Forbidden(Scope::Admin)),
            ApiError::Auth(AuthError::Hidden),
            ApiError::OriginNotAllowed("o".into()),
            ApiError::HostNotAllowed("h".into()),
            ApiError::BodyTimeout { seconds: 1.0 },
            ApiError::BadRequest,
            ApiError::UriTooLong,
            ApiError::HeadersTooLarge,
            ApiError::NotReady("x"),
            ApiError::Internal,
        ]
    }

    #[test]
    fn the_codes_are_exactly_those_of_the_contract() {
        let spec: serde_yaml::Value =
            serde_yaml::from_str(include_str!("../../proto/openapi.yaml")).expect("openapi.yaml is YAML");
        let documented: BTreeSet<&str> = spec["components"]["schemas"]["Error"]["properties"]["error"]["properties"]["code"]
            ["enum"]
            .as_sequence()
            .expect("the error codes")
            .iter()
            .filter_map(|c| c.as_str())
            .collect();
        let used: BTreeSet<&str> = cases().iter().map(ApiError::code).collect();
        assert_eq!(used, documented);
    }

    #[test]
    fn statuses_are_errors_and_a_503_or_429_asks_to_retry() {
        for case in cases() {
            let status = case.status();
            assert!(status.is_client_error() || status.is_server_error(), "{}: {status}", case.code());
            let asks_to_retry = matches!(status, StatusCode::SERVICE_UNAVAILABLE | StatusCode::TOO_MANY_REQUESTS);
            let response = case.into_response();
            assert_eq!(response.headers().contains_key(header::RETRY_AFTER), asks_to_retry, "{status}");
        }
        let header = |e: ApiError, name| e.into_response().headers().get(name).and_then(|v| v.to_str().ok()).map(str::to_string);
        assert_eq!(header(ApiError::RateLimited { seconds: 3 }, header::RETRY_AFTER).as_deref(), Some("3"));
        assert_eq!(header(ApiError::Auth(AuthError::Missing), header::WWW_AUTHENTICATE).as_deref(), Some("Bearer"));
        let scope = header(ApiError::Auth(AuthError::Forbidden(Scope::Read)), header::WWW_AUTHENTICATE);
        assert!(scope.is_some_and(|v| v.contains("insufficient_scope")));
    }

    #[test]
    fn every_case_is_a_grpc_error_and_retryable_ones_are_unavailable() {
        for case in cases() {
            let code = case.grpc_code();
            assert_ne!(code, tonic::Code::Ok, "{}", case.code());
            assert_eq!(code == tonic::Code::Unavailable, case.status() == StatusCode::SERVICE_UNAVAILABLE, "{}", case.code());
        }
        assert_eq!(ApiError::UnknownModel("m".into()).grpc_code(), tonic::Code::NotFound);
        // Counted with the status the HTTP routes would have given.
        for case in [ApiError::Overloaded, ApiError::UnknownModel("m".into()), ApiError::TensorShape("x".into())] {
            assert_eq!(ApiError::http_status_of(case.grpc_code()), case.status().as_u16(), "{}", case.code());
        }
        assert_eq!(ApiError::TensorShape("x".into()).grpc_code(), tonic::Code::InvalidArgument);
        let stale = ApiError::Stream(StreamError::StaleSeq { seq: 1, last: 2 });
        assert_eq!(stale.grpc_code(), tonic::Code::FailedPrecondition);
        let body: serde_json::Value = serde_json::from_str(&stale.to_oip_json()).expect("JSON");
        assert_eq!(body, serde_json::json!({"error": stale.to_string()}));
    }
}
