//! The sample frames README's commands send (`examples/frames/`, written by
//! `cargo run --example sample_frames`) fit the built-in models, and their replies mean
//! something: a normal stream is not all alarms, and the wafer sample's faulty wafer is one.

use std::path::Path;

use expectd::filter::{step, Model, RoleState};

fn model(name: &str) -> Model {
    let models = expectd::builtin::builtin_models().expect("built-in models");
    models.into_iter().find(|f| f.model.name() == name).expect("a built-in model").model
}

/// The fault score of each frame of `file`, stepped through `model` as one stream.
fn fault_scores(model: &Model, file: &str) -> Vec<f32> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/frames").join(file);
    let text = std::fs::read_to_string(&path).expect("sample frames");
    let mut state = RoleState::new(model);
    let mut scores = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let request: serde_json::Value = serde_json::from_str(line).expect("one JSON request a line");
        assert_eq!(request["seq"].as_u64(), Some(i as u64 + 1), "{file}: seq of line {}", i + 1);
        let frame: Vec<f32> = serde_json::from_value(request["frame"].clone()).expect("a frame of numbers");
        assert_eq!(frame.len(), model.shape().len(), "{file}: frame length for {}", model.name());
        let next = step(model, &state, &frame).expect("steps");
        scores.push(next.result.fault_score);
        state = next.state;
    }
    scores
}

#[test]
fn lane_and_hand_samples_are_streams_the_models_expect() {
    let lane = fault_scores(&model("lane"), "lane.jsonl");
    assert!(lane.len() >= 5);
    // After a short warm-up (the lane model's expectation is drawn from the last two frames)
    // the stream raises no alarm.
    assert!(lane[3..].iter().all(|&s| s < 0.99), "lane fault scores {lane:?}");
    for name in ["hand", "hands"] {
        let scores = fault_scores(&model(name), "people.jsonl");
        assert!(scores[1..].iter().all(|&s| s < 0.99), "{name} fault scores {scores:?}");
    }
}

#[test]
fn the_wafer_sample_ends_with_a_fault_the_model_flags() {
    let scores = fault_scores(&model("wafer"), "wafer.jsonl");
    let (last, good) = scores.split_last().expect("wafers");
    assert!(good.iter().all(|&s| s < 0.99), "good wafers {good:?}");
    assert!(*last >= 0.99, "the faulty wafer scored {last}");
}

#[test]
fn the_binary_sample_is_the_first_lane_frame_as_little_endian_f32() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/frames");
    let bytes = std::fs::read(dir.join("lane.f32")).expect("lane.f32");
    let text = std::fs::read_to_string(dir.join("lane.jsonl")).expect("lane.jsonl");
    let first: serde_json::Value = serde_json::from_str(text.lines().next().expect("a line")).expect("json");
    let frame: Vec<f32> = serde_json::from_value(first["frame"].clone()).expect("frame");
    let decoded: Vec<f32> = bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    assert_eq!(decoded, frame);
}
