//! Each built-in model in `models/` is exactly what `expectd train <kind> --seed 1` makes today,
//! so what the server embeds is reproducible from the code and the seed.

use clap::Parser;

#[test]
fn every_built_in_model_is_what_train_seed_1_makes() {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut stale = Vec::new();
    for (file, shipped) in expectd::builtin::BUILTIN {
        let kind = file.trim_end_matches(".model");
        let out = dir.path().join(file);
        let out_arg = out.to_string_lossy().into_owned();
        let cli = expectd::cli::Cli::try_parse_from(["expectd", "train", kind, "--seed", "1", "--out", &out_arg])
            .expect("valid command");
        expectd::cli::run(cli).expect("trains");
        let built = std::fs::read(&out).expect("written");
        if built != *shipped {
            stale.push(kind.to_string());
        }
    }
    assert!(stale.is_empty(), "stale built-in models {stale:?}: run `expectd train <kind> --seed 1 --out models/<kind>.model`");
}
