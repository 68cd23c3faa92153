//! The real server, in-process on 127.0.0.1:0, from outside: its HTTP routes, its WebSocket and
//! its bounded, snapshotted state. One test binary, since each binary linking the server costs
//! its own optimised build of axum's generic code.

mod common;
mod http;
mod state;
mod ws;
