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

use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::Arc;

use futures_util::{FutureExt, Stream, StreamExt};
use tokio::net::TcpListener;
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::{ReceiverStream, TcpListenerStream};
use tonic::{Request, Response, Status, Streaming};
use tracing::info;

use super::infer::{self, Oip, Param, Params, Stepping, EXTENSIONS, PLATFORM, SERVER_NAME};
use super::outputs::{self, Declared, Output};
use super::tensor::{self, Contents, InputHead, TensorError};
use crate::auth::{bearer, Principal, Scope};
use crate::server::app::stopped;
use crate::server::error::ApiError;
use crate::server::metrics::Transport;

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

/// Serves the service on `listener` until `stopping` turns true; open streams end then.
pub async fn serve(listener: TcpListener, oip: Arc<Oip>, stopping: watch::Receiver<bool>) -> Result<(), tonic::transport::Error> {
    let max_message = oip.app.max_body;
    let service = GrpcInferenceServiceServer::new(Grpc { oip }).max_decoding_message_size(max_message);
    // Small messages both ways: Nagle's algorithm would hold replies back.
    let incoming = TcpListenerStream::new(listener).map(|accepted| {
        if let Ok(socket) = &accepted {
            let _ = socket.set_nodelay(true);
        }
        accepted
    });
    tonic::transport::Server::builder().add_service(service).serve_with_incoming_shutdown(incoming, stopped(stopping)).await
}

struct Grpc {
    oip: Arc<Oip>,
}

fn status(e: ApiError) -> Status {
    Status::new(e.grpc_code(), e.to_string())
}

impl Grpc {
    /// The caller, if it may do what `scope` covers (the same token check as the HTTP routes).
    fn principal<T>(&self, request: &Request<T>, scope: Scope) -> Result<Principal, Status> {
        let token = request.metadata().get("authorization").and_then(|v| bearer(v.as_bytes()));
        self.oip.app.access.tokens().check(token, scope, None).map_err(|e| status(ApiError::Auth(e)))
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
        let model = self.oip.model(&r.name, Some(r.version.as_str())).map_err(status)?;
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
        let admitted = self.admit(&principal, request.remote_addr()).map(|()| request.into_inner());
        let mut replies = self.run(vec![admitted], &principal).await;
        match replies.pop() {
            Some(Ok(response)) => Ok(Response::new(response)),
            Some(Err(e)) => Err(status(e)),
            None => Err(status(ApiError::Internal)),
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
