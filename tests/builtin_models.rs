//! Each built-in model in `models/` is exactly what its `expectd train ... --seed 1` makes today,
//! so what the server embeds is reproducible from the code and the seed.

use clap::Parser;

#[test]
fn every_built_in_model_is_what_train_seed_1_makes() {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut stale = Vec::new();
    for builtin in expectd::builtin::BUILTIN {
        let out = dir.path().join(builtin.file);
        let out_arg = out.to_string_lossy().into_owned();
        let tail = ["--seed", "1", "--out", &out_arg];
        let args = ["expectd", "train"].iter().chain(builtin.train).chain(&tail);
        let cli = expectd::cli::Cli::try_parse_from(args).expect("valid command");
        expectd::cli::run(cli).expect("trains");
        let built = std::fs::read(&out).expect("written");
        if built != builtin.bytes {
            stale.push(builtin.file);
        }
    }
    assert!(
        stale.is_empty(),
        "stale built-in models {stale:?}: run `expectd train <recipe> --seed 1 --out models/<file>` (builtin::BUILTIN)"
    );
}
