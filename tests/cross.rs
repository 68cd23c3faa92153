//! The 10×10 cross reproduction end to end (paper Fig. 2).

use expectd::tasks::cross;

#[test]
fn task_hidden_units_attend_to_the_crosses() {
    let r = cross::run(1, 1200).expect("runs");
    assert!(r.plain.accuracy >= 0.95, "accuracy {}", r.plain.accuracy);
    assert!(r.plain.attended_iou >= 0.9, "attended IoU {}", r.plain.attended_iou);
}

#[test]
fn only_the_task_trained_hidden_layer_ignores_the_distractor() {
    // Mean over three seeds: how much a single seed's IRRE or autoencoder spends on the bar varies.
    let runs: Vec<_> = (1..=3).map(|seed| cross::run(seed, 1200).expect("runs")).collect();
    let mean = |f: fn(&cross::CrossReport) -> f32| runs.iter().map(f).sum::<f32>() / runs.len() as f32;
    let modified = mean(|r| r.modified_irre.distractor_attended);
    let irre = mean(|r| r.irre.distractor_attended);
    let autoencoder = mean(|r| r.autoencoder.distractor_attended);
    assert!(runs.iter().all(|r| r.modified_irre.accuracy >= 0.95));
    assert!(modified < 0.02, "modified IRRE attends {modified} of bar pixels");
    assert!(irre > modified + 0.05, "IRRE {irre} vs modified IRRE {modified}");
    assert!(autoencoder > modified + 0.05, "autoencoder {autoencoder} vs modified IRRE {modified}");
}

#[test]
fn same_seed_same_result() {
    let a = cross::run(3, 400).expect("runs");
    let b = cross::run(3, 400).expect("runs");
    assert_eq!(a.plain, b.plain);
    assert_eq!(a.irre, b.irre);
}
