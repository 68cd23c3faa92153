//! The real server on 127.0.0.1:0, from outside: in-process, its HTTP routes, its WebSocket and
//! its bounded, snapshotted state; as its own process (`robust`), bad inputs and bad disks. One test
//! binary, since each binary linking the server costs its own optimised build of axum's generic
//! code.

mod common;
mod http;
mod robust;
mod state;
mod ws;
