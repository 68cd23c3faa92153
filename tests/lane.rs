//! Lane tracking end to end: generated seeds, user folders of PNG frames, and `expectd filter`.

use std::path::{Path, PathBuf};

use expectd::dataset::pixel_to_fraction;
use expectd::filter::{step, Model, Role, RoleState, Surprise};
use expectd::modelfile::{self, ModelFile, ModelKind};
use expectd::tasks::filter_frames::filter_folder;
use expectd::tasks::lane::data::{self, LaneSequence};
use expectd::tasks::lane::eval::{run_seed, run_user, Size};
use expectd::tasks::lane::road::{self, Scene, COLS, ROWS};
use expectd::tasks::lane::train::{train, Recipe, GAIN, HIDDEN, SURPRISE};
use expectd::tasks::lane::SurpriseRule;

/// Small enough for the test suite, large enough for the tracker to learn.
const SHORT: Size = Size { train_sequences: 16, valid_sequences: 5, test_sequences: 10, frames: 30 };

/// Attention must beat the baseline by at least 10% on the short seeds' mean error.
const MARGIN: f32 = 0.9;

/// The basis width a de-emphasising stream state holds.
fn basis_len(state: &RoleState) -> Option<usize> {
    match state {
        RoleState::Deemphasize(s) => s.basis.as_ref().map(|b| b.len()),
        _ => None,
    }
}

fn surprise(model: &Model) -> Option<Surprise> {
    match model.role() {
        Role::Deemphasize(d) => Some(d.surprise()),
        _ => None,
    }
}

fn repo_file(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// Writes `sequences` as a user data folder: `frames/sNN/TTTT.png` and `labels.csv` (`x` as a
/// fraction of the width).
fn write_folder(dir: &Path, sequences: &[LaneSequence]) {
    let mut labels = String::from("frame,x\n");
    for (i, seq) in sequences.iter().enumerate() {
        for (t, (frame, label)) in seq.frames.iter().zip(&seq.labels).enumerate() {
            let rel = format!("s{i:02}/{t:04}.png");
            let img = image::GrayImage::from_fn(COLS as u32, ROWS as u32, |x, y| {
                image::Luma([((frame[y as usize * COLS + x as usize] + 1.0) * 127.5).round() as u8])
            });
            let path = dir.join("frames").join(&rel);
            std::fs::create_dir_all(path.parent().expect("frame folder")).expect("create frame folder");
            img.save(&path).expect("write frame");
            if let Some(x) = label {
                labels += &format!("{rel},{}\n", pixel_to_fraction(*x, COLS));
            }
        }
    }
    std::fs::write(dir.join("labels.csv"), labels).expect("write labels");
}

/// Short seeds vary a lot (one lock-on event moves a seed's error by a pixel), so the claim is
/// checked on the mean of three seeds, with a margin, not on one seed that happens to win.
#[test]
fn attention_beats_the_unfiltered_baseline_on_short_seeds() {
    // The seeds are independent: train them side by side.
    let reports: Vec<_> = std::thread::scope(|s| {
        let runs: Vec<_> =
            (1..=3).map(|seed| s.spawn(move || run_seed(seed, SHORT, &Recipe::attention()).expect("seed runs"))).collect();
        runs.into_iter().map(|r| r.join().expect("seed thread")).collect()
    });
    for r in &reports {
        assert!(r.all.baseline.is_finite() && r.all.attention.is_finite() && r.all.attention > 0.0);
        assert_eq!(r.per_distractor.len(), road::Distractor::ALL.len() + 1);
    }
    let mean = |f: fn(&expectd::tasks::lane::eval::Comparison) -> f32| reports.iter().map(|r| f(&r.all)).sum::<f32>() / 3.0;
    let (baseline, attention) = (mean(|c| c.baseline), mean(|c| c.attention));
    assert!(
        attention < MARGIN * baseline,
        "mean attention MAE {attention} is not below {MARGIN} × mean baseline MAE {baseline} (per seed: {:?})",
        reports.iter().map(|r| (r.all.baseline, r.all.attention)).collect::<Vec<_>>()
    );
}

/// The shipped model filters with the recipe's rule, and its stream state carries what that
/// rule needs: the last two frames' hidden units.
#[test]
fn the_built_in_lane_model_measures_surprise_against_the_last_two_frames() {
    let models = expectd::builtin::builtin_models().expect("built-in models");
    let lane = &models.iter().find(|f| f.model.name() == "lane").expect("a built-in lane model").model;
    let Role::Deemphasize(role) = lane.role() else { panic!("lane de-emphasises") };
    assert_eq!((role.gain(), role.surprise()), (GAIN, SURPRISE));
    let frames = road::generate(&Scene::test(), 1, 3, 7).remove(0).frames;
    let mut state = RoleState::new(lane);
    for frame in &frames {
        let next = step(lane, &state, frame).expect("valid frame");
        assert_eq!(basis_len(&next.state), Some(2 * HIDDEN));
        state = next.state;
    }
}

#[test]
fn the_same_seed_trains_the_same_model() {
    let train_set = road::generate(&Scene::training(), 4, 20, 5);
    let valid = road::generate(&Scene::training(), 2, 20, 6);
    let recipe = Recipe { max_rounds: 2, epochs: 5, ..Recipe::attention() };
    let a = train(&train_set, &valid, &recipe, 3).expect("train");
    let b = train(&train_set, &valid, &recipe, 3).expect("train");
    assert_eq!(a.model, b.model);
    let Role::Deemphasize(role) = a.model.role() else { panic!("lane de-emphasises") };
    assert!(role.learned().calibration().is_some());
}

#[test]
fn the_papers_one_frame_rule_can_still_be_trained_and_keeps_the_first_file_version() {
    let train_set = road::generate(&Scene::training(), 4, 20, 5);
    let valid = road::generate(&Scene::training(), 2, 20, 6);
    let short = |rule: SurpriseRule| Recipe { max_rounds: 2, epochs: 5, ..rule.recipe() };
    let one = train(&train_set, &valid, &short(SurpriseRule::OneFrame), 3).expect("train").model;
    assert_eq!(surprise(&one), Some(Surprise::Last));
    let two = train(&train_set, &valid, &short(SurpriseRule::TwoFrames), 3).expect("train").model;
    assert!(matches!(surprise(&two), Some(Surprise::LastTwo { .. })));
    // A one-frame model is written as format version 1 (readable by older expectd), the two-frame
    // one needs version 2; both read back as they were.
    for (model, version) in [(&one, 1u16), (&two, 2)] {
        let bytes = modelfile::encode(&ModelFile { kind: ModelKind::Lane, model: model.clone() }).expect("encode");
        assert_eq!(u16::from_le_bytes([bytes[8], bytes[9]]), version);
        assert_eq!(&modelfile::decode(&bytes).expect("decode").model, model);
    }
    // One frame through each: the one-frame state holds one frame's hidden units, the other two.
    let frame = &train_set[0].frames[0];
    let widths = [&one, &two].map(|m| {
        let first = step(m, &RoleState::new(m), frame).expect("step").state;
        basis_len(&step(m, &first, frame).expect("step").state)
    });
    assert_eq!(widths, [Some(HIDDEN), Some(2 * HIDDEN)]);
}

#[test]
fn user_folders_train_and_test_with_labels_as_fractions_of_width() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (train_dir, test_dir) = (dir.path().join("train"), dir.path().join("test"));
    let train_seqs = road::generate(&Scene::training(), 12, 25, 41);
    let test_seqs = road::generate(&Scene::test(), 4, 25, 42);
    write_folder(&train_dir, &train_seqs);
    write_folder(&test_dir, &test_seqs);

    let loaded = data::load(&test_dir).expect("load test folder");
    assert_eq!(loaded.len(), test_seqs.len());
    for (got, want) in loaded.iter().zip(&test_seqs) {
        for (g, w) in got.labels.iter().zip(&want.labels) {
            let (g, w) = (g.expect("label read"), w.expect("label written"));
            assert!((g - w).abs() < 1e-3, "label {w} read back as {g}");
        }
        // 8-bit grey frames come back within one grey level of what was written.
        let err = got.frames[0].iter().zip(&want.frames[0]).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(err <= 1.0 / 127.0 + 1e-4, "pixel error {err}");
    }

    let (comparison, labelled) = run_user(&train_dir, &test_dir, 1, &Recipe::attention()).expect("user data runs");
    assert_eq!(labelled, 4 * 25);
    assert!(comparison.baseline.is_finite() && comparison.attention.is_finite());
    assert!(comparison.attention < 3.0, "attention MAE {} px: the tracker did not learn", comparison.attention);
}

#[test]
fn a_folder_without_labels_is_an_error_for_training() {
    let dir = tempfile::tempdir().expect("tempdir");
    write_folder(dir.path(), &road::generate(&Scene::clean(), 1, 3, 1));
    std::fs::remove_file(dir.path().join("labels.csv")).expect("remove labels");
    assert!(data::load(dir.path()).is_err());
}

#[test]
fn filter_writes_a_triptych_and_a_csv_row_per_frame_matching_the_step_function() {
    let model = modelfile::load(&repo_file("models/lane.model")).expect("committed lane model").model;
    let dir = tempfile::tempdir().expect("tempdir");
    let seqs = road::generate(&Scene::test(), 2, 12, 77);
    write_folder(&dir.path().join("in"), &seqs);
    let out = dir.path().join("out");
    let summary = filter_folder(&model, &dir.path().join("in"), &out, 4).expect("filter runs");
    assert_eq!((summary.frames, summary.sequences), (24, 2));
    assert!(summary.mean_difference > 0.0);

    let picture = image::open(out.join("s01/0005.png")).expect("picture written").to_luma8();
    assert_eq!(picture.dimensions(), ((3 * COLS as u32 + 2) * 4, ROWS as u32 * 4));

    let csv = std::fs::read_to_string(out.join("output.csv")).expect("csv written");
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("frame,sequence,x,x_fit_error,mean_difference,fault_score"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 24);

    // The CSV's positions are the step function's on the same (decoded) frames.
    let loaded = data::load(&dir.path().join("in")).expect("reload");
    let mut state = RoleState::new(&model);
    for (row, frame) in rows.iter().skip(12).zip(&loaded[1].frames) {
        let next = step(&model, &state, frame).expect("step");
        state = next.state;
        let expectd::filter::TaskOutput::Position { values, .. } = next.result.output else { panic!("lane gives a position") };
        let written: f32 = row[2].parse().expect("x is a number");
        let fraction = pixel_to_fraction(values[0], COLS);
        assert!((written - fraction).abs() < 1e-6, "csv {written}, step {} px = {fraction}", values[0]);
    }
    assert_eq!(rows[0][4], "", "the first frame of a stream has no expectation");
    // output.csv speaks labels.csv's convention (fractions of the width): the two compare as they are.
    let labels = std::fs::read_to_string(dir.path().join("in/labels.csv")).expect("labels");
    let labelled: std::collections::HashMap<&str, f32> =
        labels.lines().skip(1).filter_map(|l| l.split_once(',')).map(|(f, x)| (f, x.parse().expect("label"))).collect();
    let errors: Vec<f32> =
        rows.iter().map(|r| (r[2].parse::<f32>().expect("x") - labelled[r[0].trim_matches('"')]).abs()).collect();
    let mean = errors.iter().sum::<f32>() / errors.len() as f32;
    assert!(mean < 2.0 / COLS as f32, "output.csv x is {mean} of the width from labels.csv's on average");
}

#[test]
fn filter_runs_other_image_models_too() {
    let model = modelfile::load(&repo_file("models/cross.model")).expect("committed cross model").model;
    let dir = tempfile::tempdir().expect("tempdir");
    let frames = dir.path().join("frames");
    std::fs::create_dir_all(&frames).expect("mkdir");
    for i in 0..3u8 {
        let img = image::GrayImage::from_fn(10, 10, |x, y| image::Luma([if x == 2 || y == 2 { 255 } else { 40 * i }]));
        img.save(frames.join(format!("{i}.png"))).expect("write");
    }
    let summary = filter_folder(&model, dir.path(), &dir.path().join("out"), 2).expect("filter runs");
    assert_eq!(summary.frames, 3);
    let csv = std::fs::read_to_string(dir.path().join("out/output.csv")).expect("csv");
    assert!(csv.starts_with("frame,sequence,class,probability,"), "{csv}");
    assert_eq!(csv.lines().count(), 4);
}

#[test]
fn train_lane_refuses_a_negative_gain_before_training() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_expectd"))
        .args(["train", "lane", "--gain", "-1", "--out", "/nonexistent/lane.model"])
        .output()
        .expect("runs");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--gain"), "{}", String::from_utf8_lossy(&out.stderr));
}
