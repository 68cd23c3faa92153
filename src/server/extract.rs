//! Request parts as the handlers need them, each rejection an [`ApiError`] with its stable code.

use axum::extract::{FromRequestParts, Path, Query};
use axum::http::request::Parts;
use serde::de::DeserializeOwned;

use super::error::ApiError;
use crate::stream::StreamId;

/// The `{stream}` of a route, checked: not UTF-8 is `bad_path`, a name outside the allowed
/// characters `bad_stream_name`.
pub struct StreamPath(pub StreamId);

impl<S: Send + Sync> FromRequestParts<S> for StreamPath {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        let Path(name) = Path::<String>::from_request_parts(parts, state).await.map_err(|e| ApiError::BadPath(e.body_text()))?;
        Ok(StreamPath(StreamId::parse(&name)?))
    }
}

/// The query string as `T`; one that does not parse is `bad_query`.
pub struct QueryOf<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequestParts<S> for QueryOf<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        let Query(query) = Query::<T>::from_request_parts(parts, state).await.map_err(|e| ApiError::BadQuery(e.body_text()))?;
        Ok(QueryOf(query))
    }
}
