//! The frame messages' codec: a JSON frame body decoded ([`frame_json`]) and a frame's reply
//! encoded ([`reply`], its float arrays by [`floats`]). Knows the wire format and the domain
//! types it carries, nothing of HTTP, the error mapping or the server's state.

mod floats;
mod frame_json;
mod reply;

pub use frame_json::FrameRequest;
pub use reply::{Fields, FrameReply, OutputWire, UnknownField};
