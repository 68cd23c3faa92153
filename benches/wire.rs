//! JSON decode of a lane frame and encode of a full and a trimmed reply, as the server does them.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use expectd::filter::{step, RoleState};
use expectd::server::codec::{Fields, FrameReply, FrameRequest};
use expectd::stream::Processed;

fn bench_wire(c: &mut Criterion) {
    let models = expectd::builtin::builtin_models().expect("built-in models decode");
    let model = &models.iter().find(|f| f.model.name() == "lane").expect("a built-in lane model").model;
    let frame: Vec<f32> = (0..model.shape().len()).map(|i| ((i * 37 % 101) as f32 / 101.0) * 2.0 - 1.0).collect();
    let body = serde_json::json!({"model": "lane", "seq": 17, "frame": frame.iter().map(|v| (f64::from(*v) * 1e4).round() / 1e4).collect::<Vec<_>>()}).to_string();
    c.bench_function("wire/decode_lane_frame_json", |b| {
        b.iter(|| FrameRequest::from_json(black_box(body.as_bytes())).expect("valid body"))
    });
    // What the plain-shape reader saves: the same body through serde_json alone.
    c.bench_function("wire/decode_lane_frame_json_serde_only", |b| {
        b.iter(|| serde_json::from_slice::<FrameRequest>(black_box(body.as_bytes())).expect("valid body"))
    });

    let first = step(model, &RoleState::new(model), &frame).expect("valid frame");
    let result = step(model, &first.state, &frame).expect("valid frame").result;
    let processed = Processed { seq: 17, gap: false, replayed: false, created: false, result };
    for (name, fields) in [("full", None), ("output_fault_score", Some("output,fault_score"))] {
        let reply =
            FrameReply { stream: "cam1", model, processed: &processed, fields: Fields::parse(fields).expect("valid fields") };
        c.bench_function(&format!("wire/encode_lane_reply_{name}"), |b| b.iter(|| black_box(&reply).to_json().expect("encodes")));
    }
}

criterion_group!(benches, bench_wire);
criterion_main!(benches);
