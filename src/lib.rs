//! expectd: filters live data streams with learned expectations (S. Baluja, "Using Expectation
//! to Guide Processing", NIPS 1997).
//!
//! The math (`net`, `filter`) is the `expectd-core` crate (`crates/core`), pure and knowing
//! nothing of I/O, re-exported here; `tasks` reproduces the paper's
//! applications on generated and user data; `stream` keeps per-stream state; `server` is the
//! thin HTTP/WebSocket layer; `demo` feeds generated streams to it; `cli` is what `main.rs` dispatches to.

pub mod auth;
pub mod builtin;
pub mod cli;
pub mod dataset;
pub mod demo;
pub mod loadgen;
pub mod modelfile;
pub mod progress;
pub mod report;
pub mod server;
pub mod stream;
pub mod tasks;
pub mod transfer;

pub use expectd_core::{filter, net};
