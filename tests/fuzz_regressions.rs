//! Every input a fuzz target once failed on (`tests/fuzz_regressions/<target>/`), run through the
//! same check as the target (`tests/fuzz_checks`), so a fixed finding stays fixed.

mod fuzz_checks;

use std::path::Path;

fn replay(target: &str, check: fn(&[u8])) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz_regressions").join(target);
    let Ok(entries) = std::fs::read_dir(&dir) else { return };
    for entry in entries {
        let path = entry.expect("entry").path();
        let input = std::fs::read(&path).expect("input");
        if std::panic::catch_unwind(|| check(&input)).is_err() {
            panic!("{} fails again", path.display());
        }
    }
}

#[test]
fn frame_json() {
    replay("frame_json", fuzz_checks::frame_json);
}

#[test]
fn frame_binary() {
    replay("frame_binary", fuzz_checks::frame_binary);
}

#[test]
fn model_file() {
    replay("model_file", fuzz_checks::model_file);
}

#[test]
fn snapshot() {
    replay("snapshot", fuzz_checks::snapshot);
}

#[test]
fn image() {
    replay("image", fuzz_checks::image);
}
