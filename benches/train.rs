//! Training time of each built-in model: its `expectd train ... --seed 1`, the command that makes
//! its file in `models/` (data generation, the recipe, and writing the file).

use clap::Parser;
use criterion::{criterion_group, criterion_main, Criterion, SamplingMode};

fn bench_training(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut group = c.benchmark_group("train");
    // Seconds per run: the fewest samples criterion allows, taken one run each.
    group.sample_size(10).sampling_mode(SamplingMode::Flat);
    for builtin in expectd::builtin::BUILTIN {
        let name = builtin.file.trim_end_matches(".model");
        let out = dir.path().join(builtin.file).to_string_lossy().into_owned();
        let args: Vec<&str> =
            ["expectd", "train"].iter().chain(builtin.train).chain(&["--seed", "1", "--out", &out]).copied().collect();
        group.bench_function(name, |b| {
            b.iter(|| {
                let cli = expectd::cli::Cli::try_parse_from(&args).expect("valid command");
                expectd::cli::run(cli).expect("trains");
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_training);
criterion_main!(benches);
