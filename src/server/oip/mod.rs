//! The Open Inference Protocol (KServe's "v2" protocol, which Triton, KServe, Seldon MLServer
//! and TorchServe speak), so their clients, load testers and gateways work unchanged: REST
//! routes beside the native API (`rest`) and the gRPC service on `--grpc-addr` (`grpc`).
//! A model is one input, `frame`, and the native reply's members as named outputs; a request's
//! `sequence_id` is a native stream, stepped by the same `frame::step` under the same seq rules,
//! metrics, events and store, so a stream is continued over either API.
//!
//! The modules, each using only those listed before it: `tensor` (datatypes, an input made into
//! a frame, binary data), `outputs` (a step as named tensors; what a model declares), `infer`
//! (what both transports share: models, sequences, outputs asked for, the step), `rest`, `grpc`.

mod grpc;
mod infer;
mod outputs;
mod rest;
mod tensor;

/// The generated messages and client, for clients in this crate and its tests.
pub use grpc::proto;
pub(super) use grpc::serve as serve_grpc;
pub(super) use infer::Oip;
pub(super) use rest::router;
