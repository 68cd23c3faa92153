//! Training time of each built-in model: `expectd train <kind> --seed 1`, the command that makes
//! `models/<kind>.model` (data generation, the recipe, and writing the file).

use clap::Parser;
use criterion::{criterion_group, criterion_main, Criterion, SamplingMode};

fn bench_training(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut group = c.benchmark_group("train");
    // Seconds per run: the fewest samples criterion allows, taken one run each.
    group.sample_size(10).sampling_mode(SamplingMode::Flat);
    for (file, _) in expectd::builtin::BUILTIN {
        let kind = file.trim_end_matches(".model");
        let out = dir.path().join(file).to_string_lossy().into_owned();
        group.bench_function(kind, |b| {
            b.iter(|| {
                let cli = expectd::cli::Cli::try_parse_from(["expectd", "train", kind, "--seed", "1", "--out", &out])
                    .expect("valid command");
                expectd::cli::run(cli).expect("trains");
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_training);
criterion_main!(benches);
