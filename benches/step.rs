//! One step of each built-in model, with and without its filtering role.

use std::hint::black_box;
use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion};
use expectd::filter::{step, Role, StreamState};
use expectd::modelfile;

fn bench_steps(c: &mut Criterion) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let mut files: Vec<_> =
        std::fs::read_dir(&dir).map(|d| d.filter_map(Result::ok).map(|e| e.path()).collect()).unwrap_or_default();
    files.sort();
    for path in files.iter().filter(|p| p.extension().is_some_and(|e| e == "model")) {
        let Ok(model) = modelfile::load(path) else { continue };
        let frame: Vec<f32> = (0..model.shape.len()).map(|i| ((i * 37 % 101) as f32 / 101.0) * 0.5).collect();
        let warm = step(&model, &StreamState::default(), &frame).expect("valid frame");
        let warm = step(&model, &warm.state, &frame).expect("valid frame").state;
        c.bench_function(&format!("step/{}/{}", model.name, model.role.name()), |b| {
            b.iter(|| step(black_box(&model), black_box(&warm), black_box(&frame)))
        });
        if !matches!(model.role, Role::Observe | Role::Emphasize { .. }) {
            let mut plain = model.clone();
            plain.role = Role::Observe;
            if plain.validate().is_ok() {
                c.bench_function(&format!("step/{}/unfiltered", model.name), |b| {
                    b.iter(|| step(black_box(&plain), black_box(&warm), black_box(&frame)))
                });
            }
        }
    }
}

criterion_group!(benches, bench_steps);
criterion_main!(benches);
