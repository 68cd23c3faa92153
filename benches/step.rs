//! One step of each built-in model, with and without its filtering role (the wafer model on
//! generated traces, a good and a faulty one).

use std::hint::black_box;
use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion};
use expectd::filter::{step, Model, Observe, Role, RoleState};
use expectd::modelfile::{self, ModelFile, ModelKind};
use expectd::tasks::wafer::generator::generate;

fn bench_steps(c: &mut Criterion) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let mut files: Vec<_> =
        std::fs::read_dir(&dir).map(|d| d.filter_map(Result::ok).map(|e| e.path()).collect()).unwrap_or_default();
    files.sort();
    for path in files.iter().filter(|p| p.extension().is_some_and(|e| e == "model")) {
        let Ok(ModelFile { kind, model }) = modelfile::load(path) else { continue };
        if kind == ModelKind::Wafer {
            bench_wafer_stream(c, &model);
            continue;
        }
        let frame: Vec<f32> = (0..model.shape().len()).map(|i| ((i * 37 % 101) as f32 / 101.0) * 0.5).collect();
        let warm = warm_state(&model, &frame);
        c.bench_function(&format!("step/{}/{}", model.name(), model.role().name()), |b| {
            b.iter(|| step(black_box(&model), black_box(&warm), black_box(&frame)))
        });
        // The same task network and expectation, observing instead of filtering.
        if let Role::Deemphasize(d) = model.role() {
            let plain = Model::new(model.name(), model.input().clone(), Role::Observe(Observe::new(d.learned().clone())))
                .expect("the same parts");
            // Its own state: a role may keep a basis of another width (two frames' hidden units).
            let warm = warm_state(&plain, &frame);
            c.bench_function(&format!("step/{}/unfiltered", model.name()), |b| {
                b.iter(|| step(black_box(&plain), black_box(&warm), black_box(&frame)))
            });
        }
    }
}

/// The state after two steps of `frame`: a previous expectation, as a running stream has.
fn warm_state(model: &Model, frame: &[f32]) -> RoleState {
    let first = step(model, &RoleState::new(model), frame).expect("valid frame");
    step(model, &first.state, frame).expect("valid frame").state
}

/// A wafer model steps real traces: a generated run is fed in order up to a good wafer and up to
/// a faulty one (a made-up ramp is judged a fault, which takes the winsorised feed branch).
fn bench_wafer_stream(c: &mut Criterion, model: &Model) {
    let run = generate(400, 7);
    let row = |i: usize| run.traces.row(i).to_vec();
    let state_before =
        |end: usize| (0..end).fold(RoleState::new(model), |state, i| step(model, &state, &row(i)).expect("valid trace").state);
    let good = (50..run.labels.len()).find(|&i| run.labels[i].is_none()).expect("a good wafer");
    let faulty = (50..run.labels.len()).find(|&i| run.labels[i].is_some()).expect("a faulty wafer");
    for (name, index) in [("good", good), ("faulty", faulty)] {
        let (state, frame) = (state_before(index), row(index));
        c.bench_function(&format!("step/{}/{}/{name}_wafer", model.name(), model.role().name()), |b| {
            b.iter(|| step(black_box(model), black_box(&state), black_box(&frame)))
        });
    }
}

criterion_group!(benches, bench_steps);
criterion_main!(benches);
