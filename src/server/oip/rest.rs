//! The protocol's REST routes (`/v2/...`), beside the native API on the same listener, behind
//! the same access checks (`access::admit`, scopes in `access::scope_of`): health, server and
//! model metadata, and inference with the binary tensor data extension both ways. A request
//! body is JSON, or, with `Inference-Header-Content-Length: N`, N bytes of JSON followed by
//! the inputs' binary data; a reply carries binary outputs the same way. Every error of these
//! routes is the protocol's `{"error": MESSAGE}` with the native API's status.

use std::sync::Arc;

use axum::body::{Body, Bytes};
use axum::extract::rejection::PathRejection;
use axum::extract::{Path, Request, State};
use axum::http::{header, HeaderMap, HeaderName, HeaderValue, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Extension, Router};
use http_body_util::BodyExt;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::infer::{self, Oip, Param, Params, Stepping, EXTENSIONS, PLATFORM, SERVER_NAME};
use super::outputs::{self, Declared, Output};
use super::tensor::{self, Elements, InputHead, TensorError, Values};
use crate::auth::Principal;
use crate::server::access;
use crate::server::app::App;
use crate::server::error::{ApiError, ErrorCode};
use crate::server::listen::{read_body, Peer};
use crate::server::metrics::Transport;
use crate::stream::CatalogModel;

/// The binary tensor data extension's header: the length of the JSON before the binary data.
pub static HEADER_LENGTH: HeaderName = HeaderName::from_static("inference-header-content-length");

/// The `/v2` routes, with their own access layer and error shape, to merge into the data router.
pub fn router(app: &Arc<App>) -> Router<Arc<App>> {
    Router::new()
        .route("/v2", get(server_metadata))
        .route("/v2/health/live", get(live))
        .route("/v2/health/ready", get(ready))
        .route("/v2/models/{model}", get(model_metadata))
        .route("/v2/models/{model}/versions/{version}", get(model_metadata))
        .route("/v2/models/{model}/ready", get(model_ready))
        .route("/v2/models/{model}/versions/{version}/ready", get(model_ready))
        .route("/v2/models/{model}/infer", post(infer))
        .route("/v2/models/{model}/versions/{version}/infer", post(infer))
        .route_layer(axum::middleware::from_fn_with_state(app.access.clone(), access::admit))
        .layer(axum::middleware::from_fn(protocol_errors))
        .with_state(Arc::new(Oip::new(app.clone())))
}

/// Every error reply of these routes (the access checks', the handlers', the extractors') in
/// the protocol's shape; status and headers are kept.
async fn protocol_errors(request: Request, next: Next) -> Response {
    let response = next.run(request).await;
    if response.extensions().get::<ErrorCode>().is_none() {
        return response;
    }
    let (mut parts, body) = response.into_parts();
    let native = body.collect().await.map(|b| b.to_bytes()).unwrap_or_default();
    let message = serde_json::from_slice::<Value>(&native)
        .ok()
        .and_then(|v| v["error"]["message"].as_str().map(str::to_string))
        .unwrap_or_else(|| parts.status.canonical_reason().unwrap_or("error").to_string());
    parts.headers.remove(header::CONTENT_LENGTH);
    Response::from_parts(parts, Body::from(serde_json::json!({ "error": message }).to_string()))
}

#[derive(Deserialize)]
struct ModelPath {
    model: String,
    version: Option<String>,
}

fn model_path(path: Result<Path<ModelPath>, PathRejection>) -> Result<ModelPath, ApiError> {
    path.map(|Path(p)| p).map_err(|e| ApiError::BadPath(e.body_text()))
}

fn json(value: &impl Serialize) -> Result<Response, ApiError> {
    let text = serde_json::to_string(value).map_err(|_| ApiError::Internal)?;
    Ok(([(header::CONTENT_TYPE, HeaderValue::from_static("application/json"))], text).into_response())
}

async fn server_metadata() -> Result<Response, ApiError> {
    json(&serde_json::json!({ "name": SERVER_NAME, "version": env!("CARGO_PKG_VERSION"), "extensions": EXTENSIONS }))
}

async fn live() -> StatusCode {
    StatusCode::OK
}

async fn ready(State(oip): State<Arc<Oip>>) -> Result<StatusCode, ApiError> {
    oip.app.ready().await.map(|()| StatusCode::OK)
}

async fn model_ready(State(oip): State<Arc<Oip>>, path: Result<Path<ModelPath>, PathRejection>) -> Result<StatusCode, ApiError> {
    let path = model_path(path)?;
    oip.model(&path.model, path.version.as_deref())?;
    oip.app.ready().await.map(|()| StatusCode::OK)
}

#[derive(Serialize)]
struct TensorWire<'a> {
    name: &'a str,
    datatype: &'static str,
    shape: &'a [i64],
}

impl<'a> From<&'a Declared> for TensorWire<'a> {
    fn from(d: &'a Declared) -> Self {
        TensorWire { name: d.name, datatype: d.datatype.name(), shape: &d.shape }
    }
}

async fn model_metadata(State(oip): State<Arc<Oip>>, path: Result<Path<ModelPath>, PathRejection>) -> Result<Response, ApiError> {
    let path = model_path(path)?;
    let model = oip.model(&path.model, path.version.as_deref())?;
    let input = outputs::input(&model.model);
    json(&serde_json::json!({
        "name": model.model.name(),
        "versions": [model.version],
        "platform": PLATFORM,
        "inputs": [TensorWire::from(&input)],
        "outputs": oip.declared(model.model.name()).iter().map(TensorWire::from).collect::<Vec<_>>(),
    }))
}

/// A JSON object of parameters.
#[derive(Default, Deserialize)]
#[serde(transparent)]
struct JsonParams(serde_json::Map<String, Value>);

impl Params for JsonParams {
    fn param(&self, name: &str) -> Option<Param<'_>> {
        Some(match self.0.get(name)? {
            Value::Bool(b) => Param::Bool(*b),
            Value::String(s) => Param::Str(s),
            Value::Number(n) => match (n.as_u64(), n.as_i64()) {
                (Some(u), _) => Param::UInt(u),
                (None, Some(i)) => Param::Int(i),
                _ => Param::Float(n.as_f64().unwrap_or(f64::NAN)),
            },
            // Null, arrays and objects are no parameter value: a check names what it needs.
            _ => Param::Float(f64::NAN),
        })
    }
}

#[derive(Deserialize)]
struct InferRequest {
    #[serde(default)]
    id: Option<String>,
    #[serde(default)]
    parameters: JsonParams,
    inputs: Vec<InferInput>,
    #[serde(default)]
    outputs: Option<Vec<RequestedOutput>>,
}

#[derive(Deserialize)]
struct InferInput {
    name: String,
    shape: Vec<i64>,
    datatype: String,
    #[serde(default)]
    parameters: JsonParams,
    #[serde(default)]
    data: Option<Elements>,
}

#[derive(Deserialize)]
struct RequestedOutput {
    name: String,
    #[serde(default)]
    parameters: JsonParams,
}

fn flag(params: &JsonParams, name: &'static str, default: bool) -> Result<bool, ApiError> {
    match params.param(name) {
        None => Ok(default),
        Some(Param::Bool(b)) => Ok(b),
        Some(_) => Err(TensorError::Parameter { name, expected: "a boolean" }.into()),
    }
}

/// Where the JSON ends: the extension's header, or the whole body.
fn json_length(headers: &HeaderMap, body: usize) -> Result<usize, ApiError> {
    let Some(value) = headers.get(&HEADER_LENGTH) else { return Ok(body) };
    let length = value.to_str().ok().and_then(|v| v.trim().parse::<usize>().ok());
    length.filter(|&n| n <= body).ok_or_else(|| {
        ApiError::BadTensor(format!("{HEADER_LENGTH} must be the length of the JSON in the body ({body} bytes), got {value:?}"))
    })
}

/// The frame of a request's one input, from its JSON data or the binary data after the JSON.
fn frame_of(model: &CatalogModel, request: &InferRequest, binary: &[u8]) -> Result<Vec<f32>, ApiError> {
    let (input, datatype, count) =
        infer::frame_input(model, &request.inputs, |i| InputHead { name: &i.name, datatype: &i.datatype, shape: &i.shape })?;
    let sized = |expected: usize| match binary.len() == expected {
        true => Ok(()),
        false => Err(TensorError::BinaryTotal { expected, got: binary.len() }),
    };
    Ok(match (input.parameters.param("binary_data_size"), &input.data) {
        (Some(Param::UInt(size)), _) => {
            sized(usize::try_from(size).unwrap_or(usize::MAX))?;
            tensor::from_binary(&input.name, datatype, binary, count)?
        }
        (Some(_), _) => return Err(TensorError::Parameter { name: "binary_data_size", expected: "a byte count" }.into()),
        (None, Some(Elements(numbers))) => {
            sized(0)?;
            tensor::from_numbers(&input.name, datatype, numbers, count)?
        }
        (None, None) => return Err(TensorError::NoData { input: input.name.clone() }.into()),
    })
}

#[derive(Serialize)]
struct ReplyParameters<'a> {
    #[serde(skip_serializing_if = "Option::is_none")]
    stream: Option<&'a str>,
    seq: u64,
    gap: bool,
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    replayed: bool,
}

#[derive(Serialize)]
struct BinarySize {
    binary_data_size: usize,
}

/// An output's values as a JSON array.
struct Data<'r, 'a>(&'r Values<'a>);

impl Serialize for Data<'_, '_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self.0 {
            Values::I64(v) => [*v].serialize(s),
            values => values.floats().serialize(s),
        }
    }
}

#[derive(Serialize)]
struct OutputWire<'r, 'a> {
    name: &'static str,
    datatype: &'static str,
    shape: &'r [i64],
    #[serde(skip_serializing_if = "Option::is_none")]
    parameters: Option<BinarySize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    data: Option<Data<'r, 'a>>,
}

#[derive(Serialize)]
struct Reply<'r, 'a> {
    model_name: &'r str,
    model_version: &'r str,
    #[serde(skip_serializing_if = "Option::is_none")]
    id: Option<&'r str>,
    parameters: ReplyParameters<'r>,
    outputs: Vec<OutputWire<'r, 'a>>,
}

/// A reply's body, and the length of its JSON when binary data follows it.
struct Encoded {
    body: Vec<u8>,
    json_length: Option<usize>,
}

fn encode(
    model: &CatalogModel,
    id: Option<&str>,
    stepping: &Stepping,
    stepped: &crate::stream::Processed,
    outputs: &[(Output<'_>, bool)],
) -> Result<Encoded, ApiError> {
    let wire: Vec<OutputWire<'_, '_>> = outputs
        .iter()
        .map(|(o, binary)| OutputWire {
            name: o.name,
            datatype: o.values.datatype().name(),
            shape: &o.shape,
            parameters: binary.then(|| BinarySize { binary_data_size: o.values.binary_len() }),
            data: (!binary).then_some(Data(&o.values)),
        })
        .collect();
    let reply = Reply {
        model_name: model.model.name(),
        model_version: &model.version,
        id,
        parameters: ReplyParameters {
            stream: stepping.sequence.as_ref().map(|s| s.id.as_str()),
            seq: stepped.seq,
            gap: stepped.gap,
            replayed: stepped.replayed,
        },
        outputs: wire,
    };
    let binary: usize = outputs.iter().filter(|(_, b)| *b).map(|(o, _)| o.values.binary_len()).sum();
    let mut body = Vec::with_capacity(512 + binary);
    serde_json::to_writer(&mut body, &reply).map_err(|_| ApiError::Internal)?;
    let json_length = (binary > 0).then_some(body.len());
    for (o, _) in outputs.iter().filter(|(_, b)| *b) {
        o.values.push_binary(&mut body);
    }
    Ok(Encoded { body, json_length })
}

/// One request read, stepped and its reply encoded (on a step thread).
fn answer(
    oip: &Oip,
    model: &Arc<CatalogModel>,
    body: &[u8],
    json_length: usize,
    principal: Option<&Principal>,
) -> Result<(Encoded, Stepping), ApiError> {
    let request: InferRequest =
        serde_json::from_slice(&body[..json_length]).map_err(|e| ApiError::MalformedJson(e.to_string()))?;
    let stepping = infer::stepping(&request.parameters)?;
    let binary_default = flag(&request.parameters, "binary_data_output", false)?;
    let asked = match &request.outputs {
        None => None,
        Some(list) => {
            let asked = list
                .iter()
                .map(|o| flag(&o.parameters, "binary_data", binary_default).map(|binary| (o.name.as_str(), binary)))
                .collect::<Result<Vec<_>, _>>()?;
            oip.check_outputs(model.model.name(), asked.iter().map(|(name, _)| *name))?;
            Some(asked)
        }
    };
    let frame = frame_of(model, &request, &body[json_length..])?;
    let stepped = infer::step(&oip.app, model, &stepping, frame, principal, Transport::Http)?;
    let all = outputs::of(&stepped.model.model, &stepped.processed.result);
    let chosen = infer::select(all, asked.as_deref(), binary_default);
    let encoded = encode(model, request.id.as_deref(), &stepping, &stepped.processed, &chosen)?;
    Ok((encoded, stepping))
}

async fn infer(
    State(oip): State<Arc<Oip>>,
    principal: Option<Extension<Principal>>,
    peer: Option<Extension<Peer>>,
    path: Result<Path<ModelPath>, PathRejection>,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, ApiError> {
    let app = oip.app.clone();
    let outcome: Result<Encoded, ApiError> = async {
        let path = model_path(path)?;
        let principal = principal.map(|Extension(p)| p);
        if let Some(p) = &principal {
            app.access.admit_frame(p, peer.map(|Extension(p)| p.0.ip()))?;
        }
        let body: Bytes = read_body(body, app.max_body, app.body_timeout).await?;
        let length = json_length(&headers, body.len())?;
        let model = oip.model(&path.model, path.version.as_deref())?;
        let worker = oip.clone();
        let job = app
            .pool
            .try_run(move || answer(&worker, &model, &body, length, principal.as_ref()))
            .map_err(|_| ApiError::Overloaded)?;
        let (encoded, stepping) = job.await.unwrap_or(Err(ApiError::Internal))?;
        infer::end(&app, &stepping).await?;
        Ok(encoded)
    }
    .await;
    match outcome {
        Ok(Encoded { body, json_length: None }) => {
            Ok(([(header::CONTENT_TYPE, HeaderValue::from_static("application/json"))], body).into_response())
        }
        Ok(Encoded { body, json_length: Some(n) }) => Ok((
            [
                (header::CONTENT_TYPE, HeaderValue::from_static("application/octet-stream")),
                (HEADER_LENGTH.clone(), HeaderValue::from(n)),
            ],
            body,
        )
            .into_response()),
        Err(e) => {
            app.metrics.rejected(e.code());
            Err(e)
        }
    }
}
