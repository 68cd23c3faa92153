//! Each built-in model in `models/` is exactly what its `expectd train ... --seed 1` makes today,
//! so what the server embeds is reproducible from the code and the seed. One test per model, so
//! the trainings run side by side.

use clap::Parser;
use expectd::builtin::BUILTIN;

const TESTED: [&str; 5] = ["cross.model", "hand.model", "hands.model", "lane.model", "wafer.model"];

fn reproduces(file: &str) {
    let builtin = BUILTIN.iter().find(|b| b.file == file).expect("a built-in model");
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join(builtin.file);
    let out_arg = out.to_string_lossy().into_owned();
    let tail = ["--seed", "1", "--out", &out_arg];
    let args = ["expectd", "train"].iter().chain(builtin.train).chain(&tail);
    let cli = expectd::cli::Cli::try_parse_from(args).expect("valid command");
    expectd::cli::run(cli).expect("trains");
    let built = std::fs::read(&out).expect("written");
    assert!(
        built == builtin.bytes,
        "stale built-in model {file}: run `expectd train {} --seed 1 --out models/{file}` (builtin::BUILTIN)",
        builtin.train.join(" ")
    );
}

#[test]
fn every_built_in_model_has_its_test() {
    let mut files: Vec<&str> = BUILTIN.iter().map(|b| b.file).collect();
    files.sort_unstable();
    assert_eq!(files, TESTED, "add a test below for each new built-in model");
}

#[test]
fn cross_is_what_train_seed_1_makes() {
    reproduces("cross.model");
}

#[test]
fn hand_is_what_train_seed_1_makes() {
    reproduces("hand.model");
}

#[test]
fn hands_is_what_train_seed_1_makes() {
    reproduces("hands.model");
}

#[test]
fn lane_is_what_train_seed_1_makes() {
    reproduces("lane.model");
}

#[test]
fn wafer_is_what_train_seed_1_makes() {
    reproduces("wafer.model");
}
