//! The protocol's gRPC service (`proto/grpc_service.proto`, served with tonic on
//! `--grpc-addr`): health, metadata, `ModelInfer`, and `ModelStreamInfer`, one stream of
//! requests answered in order (an error is a reply with `error_message`; the stream goes on).
//!
//! Its own listener rather than the HTTP port: the data listener speaks HTTP/1.1 with its own
//! per-phase timers and connection cap, and gRPC needs HTTP/2, so sharing the port would mean
//! a second protocol inside that machinery. The access rules are the native routes': a token in
//! the `authorization` metadata (`Bearer TOKEN`) with `read` for metadata and `write` for
//! inference, a token's prefix bounding its sequences, `--rate-limit` per frame, `--max-body`
//! per message, and the step pool's queue (`UNAVAILABLE` when full). The Host and Origin checks
//! guard browsers, which do not speak gRPC.
//!
//! The connections obey the data listener's limits, through tonic's and hyper's own settings
//! where they have one: a cap of `--max-connections` of its own (a connection past it is sent
//! an HTTP/2 `GOAWAY` and closed, and counted), the client's preface within `--header-timeout`
//! (hyper has no handshake timeout), then HTTP/2 pings every `--idle-timeout` that must be
//! answered within `--header-timeout` and TCP keepalive (a dead peer gives its slot back), at
//! most [`MAX_STREAMS`] calls at once per connection, and a unary call answered within
//! `--body-timeout`. Every call is counted and timed in the HTTP routes' histogram and written
//! to the access log by [`Track`], the service's one layer.

use std::future::Future;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use futures_util::{FutureExt, Stream, StreamExt};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::TcpStream;
use tokio::sync::{mpsc, watch, Semaphore};
use tokio_stream::wrappers::ReceiverStream;
use tonic::codegen::http;
use tonic::transport::server::{Connected, TcpConnectInfo, TcpIncoming};
use tonic::{Request, Response, Status, Streaming};
use tracing::{debug, info, warn};

use super::infer::{self, Oip, Param, Params, Stepping, EXTENSIONS, PLATFORM, SERVER_NAME};
use super::outputs::{self, Declared, Output};
use super::tensor::{self, Contents, InputHead, TensorError};
use crate::auth::{bearer, Principal, Scope};
use crate::server::access_log::{self, Line};
use crate::server::app::{stopped, App};
use crate::server::error::ApiError;
use crate::server::listen::{self, Listener, Slot, Timeouts, MAX_REFUSING};
use crate::server::metrics::{Connections, Transport};

/// The messages and service generated from `proto/grpc_service.proto` (by `build.rs`).
#[allow(clippy::all, clippy::pedantic)]
pub mod proto {
    tonic::include_proto!("inference");
}

use proto::grpc_inference_service_server::{GrpcInferenceService, GrpcInferenceServiceServer};
use proto::infer_parameter::ParameterChoice;
use proto::model_infer_response::InferOutputTensor;
use proto::model_metadata_response::TensorMetadata;
use proto::*;

/// Requests of one stream stepped as one job on the step pool (as the WebSocket's bursts).
const MAX_BATCH: usize = 32;
/// Replies a stream holds for a client that is slow to read them.
const STREAM_BUFFER: usize = 64;
/// Calls one connection may have open at once (HTTP/2 `SETTINGS_MAX_CONCURRENT_STREAMS`; a
/// client queues the next until one ends).
pub const MAX_STREAMS: u32 = 64;
/// The HTTP/2 client preface, `PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n`: until it has come, hyper's pings
/// have not started.
const PREFACE_LEN: usize = 24;

/// Serves the service on `listener` until `stopping` turns true; open streams end then.
pub async fn serve(listener: Listener, oip: Arc<Oip>, stopping: watch::Receiver<bool>) -> Result<(), tonic::transport::Error> {
    let Listener { tcp, max_connections, timeouts, metrics, .. } = listener;
    let app = oip.app.clone();
    let service = GrpcInferenceServiceServer::new(Grpc { oip }).max_decoding_message_size(app.max_body);
    let slots = Arc::new(Semaphore::new(max_connections));
    let refusing = Arc::new(Semaphore::new(MAX_REFUSING));
    // Small messages both ways: Nagle's algorithm would hold replies back.
    let accepted = TcpIncoming::from(tcp).with_nodelay(Some(true)).with_keepalive(Some(timeouts.idle));
    let incoming = accepted.filter_map(move |accepted| {
        let (slots, refusing, metrics) = (slots.clone(), refusing.clone(), metrics.clone());
        async move {
            let socket = match accepted {
                Ok(socket) => socket,
                Err(e) => {
                    // As the data listener: out of file descriptors, a tight retry would spin.
                    warn!(error = %e, "Accept failed.");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    return None;
                }
            };
            match Slot::take(&slots, &metrics) {
                Some(slot) => Some(Ok::<_, std::io::Error>(Held::new(socket, slot, timeouts, metrics))),
                None => {
                    debug!(peer = ?socket.peer_addr().ok(), "gRPC connection refused: too many connections.");
                    if let Ok(turn) = refusing.try_acquire_owned() {
                        tokio::spawn(listen::refuse(socket, goaway(ApiError::TooManyConnections.code()), turn));
                    }
                    None
                }
            }
        }
    });
    tonic::transport::Server::builder()
        .max_concurrent_streams(MAX_STREAMS)
        .http2_keepalive_interval(Some(timeouts.idle))
        .http2_keepalive_timeout(Some(timeouts.header))
        .timeout(app.body_timeout)
        .layer(TrackLayer { app })
        .add_service(service)
        .serve_with_incoming_shutdown(incoming, stopped(stopping))
        .await
}

/// A server's HTTP/2 preface (an empty `SETTINGS`) and a `GOAWAY` refusing every stream, with
/// `ENHANCE_YOUR_CALM` and `reason` as its debug data, which clients show.
fn goaway(reason: &str) -> Vec<u8> {
    let frame = |kind: u8, payload: &[u8]| {
        let len = (payload.len() as u32).to_be_bytes();
        let mut f = vec![len[1], len[2], len[3], kind, 0, 0, 0, 0, 0];
        f.extend_from_slice(payload);
        f
    };
    const SETTINGS: u8 = 0x4;
    const GOAWAY: u8 = 0x7;
    const ENHANCE_YOUR_CALM: u32 = 0xb;
    let mut payload = 0u32.to_be_bytes().to_vec(); // the last stream processed: none
    payload.extend_from_slice(&ENHANCE_YOUR_CALM.to_be_bytes());
    payload.extend_from_slice(reason.as_bytes());
    let mut bytes = frame(SETTINGS, &[]);
    bytes.extend(frame(GOAWAY, &payload));
    bytes
}

/// An accepted socket as tonic sees it: holds its slot under the cap for as long as it lives,
/// and fails its reads when the client's preface has not come within the header timeout.
struct Held {
    io: TcpStream,
    _slot: Slot,
    /// Until the preface is in: how much of it has come, and by when the rest must.
    preface: Option<(usize, Pin<Box<tokio::time::Sleep>>)>,
    metrics: Arc<Connections>,
}

impl Held {
    fn new(io: TcpStream, slot: Slot, timeouts: Timeouts, metrics: Arc<Connections>) -> Held {
        Held { io, _slot: slot, preface: Some((0, Box::pin(tokio::time::sleep(timeouts.header)))), metrics }
    }
}

impl Connected for Held {
    type ConnectInfo = TcpConnectInfo;

    fn connect_info(&self) -> TcpConnectInfo {
        self.io.connect_info()
    }
}

impl AsyncRead for Held {
    fn poll_read(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<std::io::Result<()>> {
        let this = &mut *self;
        let before = buf.filled().len();
        let result = Pin::new(&mut this.io).poll_read(cx, buf);
        if let Some((read, deadline)) = &mut this.preface {
            *read += buf.filled().len() - before;
            if *read >= PREFACE_LEN {
                this.preface = None;
            } else if result.is_pending() && deadline.as_mut().poll(cx).is_ready() {
                this.metrics.closed(listen::Closed::HeaderTimeout.name());
                return Poll::Ready(Err(std::io::ErrorKind::TimedOut.into()));
            }
        }
        result
    }
}

impl AsyncWrite for Held {
    fn poll_write(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.io).poll_write(cx, buf)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[std::io::IoSlice<'_>],
    ) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.io).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.io).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.io).poll_shutdown(cx)
    }
}

/// What a handler tells [`Track`] about its call for the access-log line: who called, which
/// stream, and the error code of a refusal (a request extension; `Track` reads it at the end).
#[derive(Clone, Default)]
struct Note(Arc<Mutex<Noted>>);

#[derive(Default)]
struct Noted {
    principal: Option<String>,
    stream: Option<String>,
    code: Option<&'static str>,
}

impl Note {
    fn of<T>(request: &Request<T>) -> Note {
        request.extensions().get::<Note>().cloned().unwrap_or_default()
    }

    fn with(&self, f: impl FnOnce(&mut Noted)) {
        if let Ok(mut noted) = self.0.lock() {
            f(&mut noted);
        }
    }

    /// `e` as the call's status, its code noted.
    fn refused(&self, e: ApiError) -> Status {
        self.with(|n| n.code = Some(e.code()));
        status(e)
    }
}

/// The service's one layer: [`Track`] around every call.
#[derive(Clone)]
struct TrackLayer {
    app: Arc<App>,
}

impl<S> tower::Layer<S> for TrackLayer {
    type Service = Track<S>;

    fn layer(&self, inner: S) -> Track<S> {
        Track { inner, app: self.app.clone() }
    }
}

/// Times each call from its request to the end of its reply (a stream's last message), counts
/// it in `expectd_http_request_duration_seconds` with the HTTP routes (route: the call's path;
/// method: `POST`, as HTTP/2 sends it; status: the HTTP status of its gRPC code, see
/// [`ApiError::http_status_of`]) and writes its access-log line as the HTTP routes do.
#[derive(Clone)]
struct Track<S> {
    inner: S,
    app: Arc<App>,
}

type Body = tonic::body::Body;

impl<S> tower::Service<http::Request<Body>> for Track<S>
where
    S: tower::Service<http::Request<Body>, Response = http::Response<Body>>,
    S::Future: Send + 'static,
{
    type Response = http::Response<Tracked>;
    type Error = S::Error;
    type Future = Pin<Box<dyn Future<Output = Result<Self::Response, S::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), S::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut request: http::Request<Body>) -> Self::Future {
        let started = Instant::now();
        let route = route_of(request.uri().path());
        let peer = request.extensions().get::<TcpConnectInfo>().and_then(TcpConnectInfo::remote_addr);
        let note = Note::default();
        request.extensions_mut().insert(note.clone());
        let answer = self.inner.call(request);
        // Written down when dropped: with its reply, or here when the call is given up (tonic's
        // timeout drops this future).
        let mut call = Call { app: self.app.clone(), route, peer, note, started, code: None };
        Box::pin(async move {
            let response = answer.await?;
            // A refusal is a reply of headers alone, its status among them.
            call.code = grpc_status(response.headers());
            Ok(response.map(|body| Tracked { body, call }))
        })
    }
}

/// The route of a call's path: one of the service's RPCs, or `unmatched` (bounded labels).
fn route_of(path: &str) -> &'static str {
    ROUTES.iter().copied().find(|r| *r == path).unwrap_or("unmatched")
}

/// The service's RPCs as paths, each a route of the request metrics.
const ROUTES: &[&str] = &[
    "/inference.GRPCInferenceService/ServerLive",
    "/inference.GRPCInferenceService/ServerReady",
    "/inference.GRPCInferenceService/ModelReady",
    "/inference.GRPCInferenceService/ServerMetadata",
    "/inference.GRPCInferenceService/ModelMetadata",
    "/inference.GRPCInferenceService/ModelInfer",
    "/inference.GRPCInferenceService/ModelStreamInfer",
];

fn grpc_status(headers: &http::HeaderMap) -> Option<tonic::Code> {
    let value = headers.get("grpc-status")?.to_str().ok()?.parse::<i32>().ok()?;
    Some(tonic::Code::from_i32(value))
}

/// A call in flight, written down when dropped (its reply done with).
struct Call {
    app: Arc<App>,
    route: &'static str,
    peer: Option<SocketAddr>,
    note: Note,
    started: Instant,
    code: Option<tonic::Code>,
}

impl Drop for Call {
    /// A call that ended without a status (the client went away, the timeout) is `CANCELLED`.
    fn drop(&mut self) {
        let seconds = self.started.elapsed().as_secs_f64();
        let status = ApiError::http_status_of(self.code.unwrap_or(tonic::Code::Cancelled));
        self.app.metrics.request(self.route, "POST", status, seconds);
        let noted = self.note.0.lock().map(|n| (n.principal.clone(), n.stream.clone(), n.code)).unwrap_or_default();
        let line = Line {
            route: self.route,
            method: "POST",
            stream: noted.1.as_deref().map(access_log::loggable),
            peer: self.peer,
            principal: noted.0.as_deref(),
            status,
            code: noted.2,
            ms: seconds * 1000.0,
        };
        access_log::write(&self.app.log_throttle, &line);
    }
}

/// A reply body that notes the status in its trailers; its call is written down with it.
struct Tracked {
    body: Body,
    call: Call,
}

impl hyper::body::Body for Tracked {
    type Data = bytes::Bytes;
    type Error = Status;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<hyper::body::Frame<bytes::Bytes>, Status>>> {
        let polled = Pin::new(&mut self.body).poll_frame(cx);
        if let Poll::Ready(Some(Ok(frame))) = &polled {
            if let Some(code) = frame.trailers_ref().and_then(grpc_status) {
                self.call.code = Some(code);
            }
        }
        polled
    }

    fn is_end_stream(&self) -> bool {
        self.body.is_end_stream()
    }

    fn size_hint(&self) -> hyper::body::SizeHint {
        self.body.size_hint()
    }
}

struct Grpc {
    oip: Arc<Oip>,
}

fn status(e: ApiError) -> Status {
    Status::new(e.grpc_code(), e.to_string())
}

impl Grpc {
    /// The caller, if it may do what `scope` covers (the same token check as the HTTP routes),
    /// noted for the access log.
    fn principal<T>(&self, request: &Request<T>, scope: Scope) -> Result<Principal, Status> {
        let token = request.metadata().get("authorization").and_then(|v| bearer(v.as_bytes()));
        let note = Note::of(request);
        let principal = self.oip.app.access.tokens().check(token, scope, None).map_err(|e| note.refused(ApiError::Auth(e)))?;
        note.with(|n| n.principal = Some(principal.name().to_string()));
        Ok(principal)
    }

    /// Takes one frame from the caller's rate allowance.
    fn admit(&self, principal: &Principal, peer: Option<SocketAddr>) -> Result<(), ApiError> {
        self.oip.app.access.admit_frame(principal, peer.map(|p| p.ip()))
    }
}

/// gRPC's parameter map.
struct GrpcParams<'a>(&'a std::collections::HashMap<String, InferParameter>);

impl Params for GrpcParams<'_> {
    fn param(&self, name: &str) -> Option<Param<'_>> {
        Some(match self.0.get(name)?.parameter_choice.as_ref()? {
            ParameterChoice::BoolParam(b) => Param::Bool(*b),
            ParameterChoice::Int64Param(i) => Param::Int(*i),
            ParameterChoice::Uint64Param(u) => Param::UInt(*u),
            ParameterChoice::DoubleParam(f) => Param::Float(*f),
            ParameterChoice::StringParam(s) => Param::Str(s),
        })
    }
}

fn param(choice: ParameterChoice) -> InferParameter {
    InferParameter { parameter_choice: Some(choice) }
}

/// The frame of a request's one input, from its raw contents or its typed contents.
fn frame_of(model: &crate::stream::CatalogModel, request: &ModelInferRequest) -> Result<Vec<f32>, ApiError> {
    let (input, datatype, count) =
        infer::frame_input(model, &request.inputs, |i| InputHead { name: &i.name, datatype: &i.datatype, shape: &i.shape })?;
    Ok(match (request.raw_input_contents.as_slice(), &input.contents) {
        ([raw], _) => tensor::from_binary(&input.name, datatype, raw, count)?,
        ([], Some(c)) => {
            let contents = Contents {
                int: &c.int_contents,
                int64: &c.int64_contents,
                uint: &c.uint_contents,
                uint64: &c.uint64_contents,
                fp32: &c.fp32_contents,
                fp64: &c.fp64_contents,
            };
            tensor::from_contents(&input.name, datatype, &contents, count)?
        }
        ([], None) => return Err(TensorError::NoData { input: input.name.clone() }.into()),
        (raw, _) => return Err(ApiError::BadTensor(format!("{} raw_input_contents for 1 input", raw.len()))),
    })
}

fn reply(
    model: &crate::stream::CatalogModel,
    id: String,
    stepping: &Stepping,
    processed: &crate::stream::Processed,
    outputs: &[(Output<'_>, ())],
) -> ModelInferResponse {
    let mut parameters = std::collections::HashMap::new();
    if let Some(s) = &stepping.sequence {
        parameters.insert("stream".to_string(), param(ParameterChoice::StringParam(s.id.as_str().to_string())));
    }
    parameters.insert("seq".to_string(), param(ParameterChoice::Uint64Param(processed.seq)));
    parameters.insert("gap".to_string(), param(ParameterChoice::BoolParam(processed.gap)));
    if processed.replayed {
        parameters.insert("replayed".to_string(), param(ParameterChoice::BoolParam(true)));
    }
    let tensors = outputs
        .iter()
        .map(|(o, ())| InferOutputTensor {
            name: o.name.to_string(),
            datatype: o.values.datatype().name().to_string(),
            shape: o.shape.clone(),
            parameters: Default::default(),
            contents: None,
        })
        .collect();
    let raw = outputs
        .iter()
        .map(|(o, ())| {
            let mut bytes = Vec::with_capacity(o.values.binary_len());
            o.values.push_binary(&mut bytes);
            bytes
        })
        .collect();
    ModelInferResponse {
        model_name: model.model.name().to_string(),
        model_version: model.version.clone(),
        id,
        parameters,
        outputs: tensors,
        raw_output_contents: raw,
    }
}

/// One request read, stepped and answered (on a step thread).
fn answer(oip: &Oip, request: ModelInferRequest, principal: &Principal) -> Result<(ModelInferResponse, Stepping), ApiError> {
    let version = (!request.model_version.is_empty()).then_some(request.model_version.as_str());
    let model = oip.model(&request.model_name, version)?;
    let stepping = infer::stepping(&GrpcParams(&request.parameters))?;
    let asked: Option<Vec<(&str, ())>> =
        (!request.outputs.is_empty()).then(|| request.outputs.iter().map(|o| (o.name.as_str(), ())).collect());
    if let Some(asked) = &asked {
        oip.check_outputs(model.model.name(), asked.iter().map(|(name, ())| *name))?;
    }
    let frame = frame_of(&model, &request)?;
    let stepped = infer::step(&oip.app, &model, &stepping, frame, Some(principal), Transport::Grpc)?;
    let chosen = infer::select(outputs::of(&stepped.model.model, &stepped.processed.result), asked.as_deref(), ());
    let response = reply(&model, request.id.clone(), &stepping, &stepped.processed, &chosen);
    Ok((response, stepping))
}

fn metadata(d: &Declared) -> TensorMetadata {
    TensorMetadata { name: d.name.to_string(), datatype: d.datatype.name().to_string(), shape: d.shape.clone() }
}

type Answered = Result<(ModelInferResponse, Stepping), ApiError>;

impl Grpc {
    /// Steps a burst of requests of one stream as one job, in order, and ends the sequences
    /// that asked to be ended; errors are counted.
    async fn run(
        &self,
        batch: Vec<Result<ModelInferRequest, ApiError>>,
        principal: &Principal,
    ) -> Vec<Result<ModelInferResponse, ApiError>> {
        let count = batch.len();
        let (worker, who) = (self.oip.clone(), principal.clone());
        let job = self
            .oip
            .app
            .pool
            .try_run(move || batch.into_iter().map(|r| r.and_then(|r| answer(&worker, r, &who))).collect::<Vec<Answered>>());
        let answered = match job {
            Ok(job) => job.await.unwrap_or_else(|_| (0..count).map(|_| Err(ApiError::Internal)).collect()),
            Err(_) => (0..count).map(|_| Err(ApiError::Overloaded)).collect(),
        };
        let mut replies = Vec::with_capacity(count);
        for a in answered {
            let reply = match a {
                Ok((response, stepping)) => {
                    infer::end(&self.oip.app, &stepping).await.map(|()| response).map_err(ApiError::Stream)
                }
                Err(e) => Err(e),
            };
            if let Err(e) = &reply {
                self.oip.app.metrics.rejected(e.code());
            }
            replies.push(reply);
        }
        replies
    }
}

/// Whether a request ends its sequence (a burst is cut after it, so the end applies before
/// the stream's next frame).
fn ends(request: &ModelInferRequest) -> bool {
    GrpcParams(&request.parameters).param("sequence_end") == Some(Param::Bool(true))
}

type ReplyStream = Pin<Box<dyn Stream<Item = Result<ModelStreamInferResponse, Status>> + Send>>;

#[tonic::async_trait]
impl GrpcInferenceService for Grpc {
    async fn server_live(&self, _: Request<ServerLiveRequest>) -> Result<Response<ServerLiveResponse>, Status> {
        Ok(Response::new(ServerLiveResponse { live: true }))
    }

    async fn server_ready(&self, _: Request<ServerReadyRequest>) -> Result<Response<ServerReadyResponse>, Status> {
        Ok(Response::new(ServerReadyResponse { ready: self.oip.app.ready().await.is_ok() }))
    }

    async fn model_ready(&self, request: Request<ModelReadyRequest>) -> Result<Response<ModelReadyResponse>, Status> {
        self.principal(&request, Scope::Read)?;
        let r = request.get_ref();
        let known = self.oip.model(&r.name, Some(r.version.as_str())).is_ok();
        Ok(Response::new(ModelReadyResponse { ready: known && self.oip.app.ready().await.is_ok() }))
    }

    async fn server_metadata(&self, request: Request<ServerMetadataRequest>) -> Result<Response<ServerMetadataResponse>, Status> {
        self.principal(&request, Scope::Read)?;
        Ok(Response::new(ServerMetadataResponse {
            name: SERVER_NAME.to_string(),
            version: env!("CARGO_PKG_VERSION").to_string(),
            extensions: EXTENSIONS.iter().map(|e| e.to_string()).collect(),
        }))
    }

    async fn model_metadata(&self, request: Request<ModelMetadataRequest>) -> Result<Response<ModelMetadataResponse>, Status> {
        self.principal(&request, Scope::Read)?;
        let r = request.get_ref();
        let model = self.oip.model(&r.name, Some(r.version.as_str())).map_err(|e| Note::of(&request).refused(e))?;
        Ok(Response::new(ModelMetadataResponse {
            name: model.model.name().to_string(),
            versions: vec![model.version.clone()],
            platform: PLATFORM.to_string(),
            inputs: vec![metadata(&outputs::input(&model.model))],
            outputs: self.oip.declared(model.model.name()).iter().map(metadata).collect(),
        }))
    }

    async fn model_infer(&self, request: Request<ModelInferRequest>) -> Result<Response<ModelInferResponse>, Status> {
        let principal = self.principal(&request, Scope::Write)?;
        let note = Note::of(&request);
        let sequence = infer::sequence_name(&GrpcParams(&request.get_ref().parameters)).ok().flatten();
        note.with(|n| n.stream = sequence);
        let admitted = self.admit(&principal, request.remote_addr()).map(|()| request.into_inner());
        let mut replies = self.run(vec![admitted], &principal).await;
        match replies.pop() {
            Some(Ok(response)) => Ok(Response::new(response)),
            Some(Err(e)) => Err(note.refused(e)),
            None => Err(note.refused(ApiError::Internal)),
        }
    }

    type ModelStreamInferStream = ReplyStream;

    async fn model_stream_infer(
        &self,
        request: Request<Streaming<ModelInferRequest>>,
    ) -> Result<Response<Self::ModelStreamInferStream>, Status> {
        let principal = self.principal(&request, Scope::Write)?;
        let peer = request.remote_addr();
        let mut incoming = request.into_inner();
        let (replies, out) = mpsc::channel(STREAM_BUFFER);
        let this = Grpc { oip: self.oip.clone() };
        let stopping = self.oip.app.shutdown.clone();
        let (who, from) = (principal.name().to_string(), peer.map(|p| p.to_string()).unwrap_or_default());
        info!(peer = from, principal = who, "gRPC stream opened.");
        tokio::spawn(async move {
            let (mut frames, mut rejected, opened) = (0u64, 0u64, std::time::Instant::now());
            let end = 'stream: loop {
                let first = tokio::select! {
                    message = incoming.next() => message,
                    _ = stopped(stopping.clone()) => break "shutdown",
                };
                // The burst already here, up to MAX_BATCH and up to a sequence's end.
                let (mut batch, mut failed, mut next) = (Vec::new(), None, first);
                loop {
                    match next {
                        Some(Ok(r)) => {
                            let last = ends(&r);
                            batch.push(this.admit(&principal, peer).map(|()| r));
                            if last {
                                break;
                            }
                        }
                        Some(Err(e)) => {
                            failed = Some(e);
                            break;
                        }
                        None => break,
                    }
                    if batch.len() >= MAX_BATCH {
                        break;
                    }
                    match incoming.next().now_or_never() {
                        Some(message) => next = message,
                        None => break,
                    }
                }
                let closed = batch.is_empty() && failed.is_none();
                for reply in this.run(batch, &principal).await {
                    frames += 1;
                    let message = match reply {
                        Ok(response) => ModelStreamInferResponse { error_message: String::new(), infer_response: Some(response) },
                        Err(e) => {
                            rejected += 1;
                            ModelStreamInferResponse { error_message: e.to_string(), infer_response: None }
                        }
                    };
                    if replies.send(Ok(message)).await.is_err() {
                        break 'stream "client_gone";
                    }
                }
                if let Some(e) = failed {
                    let _ = replies.send(Err(e)).await;
                    break "connection_error";
                }
                if closed {
                    break "client_closed";
                }
            };
            let seconds = opened.elapsed().as_secs_f64();
            info!(peer = from, principal = who, frames, rejected, seconds, reason = end, "gRPC stream closed.");
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(out))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calls_are_labelled_by_their_rpc_and_anything_else_is_unmatched() {
        assert_eq!(route_of("/inference.GRPCInferenceService/ModelInfer"), "/inference.GRPCInferenceService/ModelInfer");
        assert_eq!(route_of("/inference.GRPCInferenceService/ModelStreamInfer"), ROUTES[6]);
        for path in ["/inference.GRPCInferenceService/ModelConfig", "/other.Service/ModelInfer", "/", &"x".repeat(10_000)] {
            assert_eq!(route_of(path), "unmatched", "{path}");
        }
        let service = <GrpcInferenceServiceServer<Grpc> as tonic::server::NamedService>::NAME;
        assert!(ROUTES.iter().all(|route| route.starts_with(&format!("/{service}/"))));
    }

    #[test]
    fn a_refusal_is_a_settings_frame_then_a_goaway_with_the_reason() {
        let bytes = goaway("too_many_connections");
        assert_eq!(bytes[..9], [0, 0, 0, 0x4, 0, 0, 0, 0, 0], "an empty SETTINGS on stream 0");
        let (head, payload) = bytes[9..].split_at(9);
        assert_eq!(head, [0, 0, 28, 0x7, 0, 0, 0, 0, 0], "a GOAWAY of 8 + 20 bytes on stream 0");
        assert_eq!(payload[..8], [0, 0, 0, 0, 0, 0, 0, 0xb], "no stream processed; ENHANCE_YOUR_CALM");
        assert_eq!(&payload[8..], b"too_many_connections");
    }
}
