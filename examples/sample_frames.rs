//! Writes the sample frames under `examples/frames/` that README's commands send: a few
//! consecutive generated frames per kind of input, one JSON request `{"seq","frame"}` per line
//! (what `curl -d @-` posts and `websocat` sends as one message a line; the model is named in
//! the URL), and one lane frame as little-endian f32. `people.jsonl` is for both `hand` and
//! `hands`. `cargo run --release --example sample_frames`; the same seed gives the same files.

use std::fmt::Write as _;
use std::path::Path;

use expectd::tasks::cross::CrossData;
use expectd::tasks::hand::scene::{self, Motion};
use expectd::tasks::lane::road::{self, Scene};
use expectd::tasks::wafer::generator;

const SEED: u64 = 7;
const FRAMES: usize = 8;

#[derive(serde::Serialize)]
struct Request<'a> {
    seq: usize,
    /// f32, so written in f32's shortest round-trip text.
    frame: &'a [f32],
}

fn write_jsonl(dir: &Path, name: &str, frames: &[Vec<f32>]) -> Result<(), Box<dyn std::error::Error>> {
    let mut text = String::new();
    for (i, frame) in frames.iter().enumerate() {
        writeln!(text, "{}", serde_json::to_string(&Request { seq: i + 1, frame })?)?;
    }
    std::fs::write(dir.join(format!("{name}.jsonl")), text)?;
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/frames");
    std::fs::create_dir_all(&dir)?;

    let lane: Vec<Vec<f32>> = road::generate(&Scene::test(), 1, FRAMES, SEED).remove(0).frames;
    write_jsonl(&dir, "lane", &lane)?;
    std::fs::write(dir.join("lane.f32"), lane[0].iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>())?;

    let people = scene::generate(Motion::Everything, FRAMES, SEED).frames;
    write_jsonl(&dir, "people", &people)?;

    // Good wafers, then the run's first faulty one, so the last reply raises the alarm.
    let run = generator::generate(200, SEED);
    let good = (0..run.labels.len()).filter(|&i| run.labels[i].is_none()).take(FRAMES - 1);
    let faulty = (0..run.labels.len()).find(|&i| run.labels[i].is_some()).ok_or("no faulty wafer")?;
    let wafers: Vec<Vec<f32>> = good.chain([faulty]).map(|i| run.traces.row(i).to_vec()).collect();
    write_jsonl(&dir, "wafer", &wafers)?;

    let crosses = CrossData::generate(FRAMES, true, SEED);
    write_jsonl(&dir, "cross", &crosses.images.rows().into_iter().map(|r| r.to_vec()).collect::<Vec<_>>())?;
    println!("wrote {}", dir.display());
    Ok(())
}
