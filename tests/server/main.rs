//! The real server from outside: in-process on 127.0.0.1:0, its HTTP routes, its WebSocket, the
//! Open Inference Protocol's REST routes and gRPC service (`oip`) and its bounded, snapshotted
//! state; as a real `expectd serve` process (`common::process`), its
//! network limits, tokens, TLS and logs (`net`, with the raw-socket client of `raw`), bad
//! inputs and bad disks (`robust`), and replicas sharing a real `redis-server` (`redis`). One test binary, since each
//! binary linking the server costs its own optimised build of axum's generic code.

mod browser;
mod common;
mod events;
mod http;
mod net;
mod oip;
mod raw;
mod redis;
mod robust;
mod state;
mod ws;
