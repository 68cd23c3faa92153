//! Runs one built-in model's step N times, for instruction-level profiling:
//! `valgrind --tool=callgrind target/release/examples/profile_step lane 10000`.
//! Also prints the fastest 100-step block's time per step: on a shared machine the fastest
//! block is the one least disturbed by other jobs (criterion's median is the figure of record).

use std::time::Instant;

use expectd::filter::{step, RoleState};

const BLOCK: usize = 100;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let name = args.next().unwrap_or_else(|| "lane".into());
    let count: usize = args.next().map(|n| n.parse()).transpose()?.unwrap_or(10_000);
    let models = expectd::builtin::builtin_models()?;
    let model = &models.iter().find(|f| f.model.name() == name).ok_or("no such built-in model")?.model;
    let frame: Vec<f32> = (0..model.shape().len()).map(|i| ((i * 37 % 101) as f32 / 101.0) * 0.5).collect();
    let mut state = RoleState::new(model);
    let mut checksum = 0.0f32;
    let mut fastest = f64::INFINITY;
    for block in 0..count.div_ceil(BLOCK) {
        let start = Instant::now();
        let steps = BLOCK.min(count - block * BLOCK);
        for _ in 0..steps {
            let next = step(model, &state, &frame)?;
            checksum += next.result.fault_score;
            state = next.state;
        }
        fastest = fastest.min(start.elapsed().as_secs_f64() / steps as f64);
    }
    println!("{name}: {count} steps, checksum {checksum}, fastest block {:.3} µs per step", fastest * 1e6);
    Ok(())
}
