//! Per-stream state and its stores (placeholder until the server lands).
