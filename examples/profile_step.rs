//! Runs one built-in model's step N times, for instruction-level profiling:
//! `valgrind --tool=callgrind target/release/examples/profile_step lane 10000`.

use expectd::filter::{step, StreamState};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let name = args.next().unwrap_or_else(|| "lane".into());
    let count: usize = args.next().map(|n| n.parse()).transpose()?.unwrap_or(10_000);
    let models = expectd::builtin::builtin_models()?;
    let model = models.iter().find(|m| m.name == name).ok_or("no such built-in model")?;
    let frame: Vec<f32> = (0..model.shape.len()).map(|i| ((i * 37 % 101) as f32 / 101.0) * 0.5).collect();
    let mut state = StreamState::default();
    let mut checksum = 0.0f32;
    for _ in 0..count {
        let next = step(model, &state, &frame)?;
        checksum += next.result.fault_score;
        state = next.state;
    }
    println!("{name}: {count} steps, checksum {checksum}");
    Ok(())
}
