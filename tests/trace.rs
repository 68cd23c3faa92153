//! User trace streams: the table reader, unlabelled calibration, `train trace` and `score`.

use std::path::PathBuf;
use std::process::Command;

use expectd::tasks::wafer::eval::run_stream;
use expectd::tasks::wafer::generator::generate;
use expectd::tasks::wafer::train::{fit_predictor, unsupervised_model, Budget};

fn normal_traces(wafers: usize, seed: u64) -> ndarray::Array2<f32> {
    let run = generate(wafers, seed);
    let normal: Vec<usize> = (0..wafers).filter(|&i| run.labels[i].is_none()).collect();
    run.traces.select(ndarray::Axis(0), &normal)
}

/// A stationary process: three slow latent AR(1) factors seen through 16 sensors, plus noise.
fn stationary_stream(rows: usize, seed: u64) -> ndarray::Array2<f32> {
    use rand::Rng;
    let mut rng = expectd::net::rng_from_seed(seed);
    let mut z = [0.0f32; 3];
    ndarray::Array2::from_shape_fn((rows, 16), |(_, j)| {
        if j == 0 {
            for v in &mut z {
                *v = 0.95 * *v + 0.3 * (rng.random::<f32>() - 0.5);
            }
        }
        let mix: f32 = z.iter().enumerate().map(|(k, v)| v * ((j * (k + 1)) as f32 * 0.4).sin()).sum();
        10.0 + mix + 0.05 * (rng.random::<f32>() - 0.5)
    })
}

#[test]
fn unlabelled_fault_score_alarms_on_about_a_fraction_a_of_normal_rows() {
    let stream = stationary_stream(5000, 7);
    let train = stream.slice(ndarray::s![..2000, ..]);
    let model = unsupervised_model("trace", train, &Budget { max_epochs: 60, ..Budget::new(7) }).expect("model");
    // Later normal rows of the same process.
    let test = stream.slice(ndarray::s![2000.., ..]);
    for a in [0.05f32, 0.2] {
        let verdicts = run_stream(&model, test, a).expect("stream");
        let share = verdicts.iter().filter(|v| v.flagged).count() as f32 / verdicts.len() as f32;
        assert!((share - a).abs() < 0.5 * a + 0.01, "a = {a}: {share} of normal rows alarmed");
    }
}

/// Faults of growing size, far beyond anything the validation rows held, each stepped from the
/// same state of a stream: their fault scores rank them (continuous, never saturated at 1), and
/// so does the raw statistic reported beside them.
#[test]
fn unlabelled_fault_scores_rank_faults_beyond_the_validation_range() {
    use expectd::filter::{step, RoleState};
    let stream = stationary_stream(2000, 11);
    let model = unsupervised_model("trace", stream.slice(ndarray::s![..1500, ..]), &Budget { max_epochs: 60, ..Budget::new(11) })
        .expect("model");
    let mut state = RoleState::new(&model);
    for row in stream.slice(ndarray::s![1500..1600, ..]).outer_iter() {
        state = step(&model, &state, &row.to_vec()).expect("step").state;
    }
    let (scores, statistics): (Vec<f32>, Vec<f32>) = [1.0f32, 2.0, 4.0, 8.0, 16.0, 32.0]
        .iter()
        .map(|&size| {
            let mut frame = stream.row(1600).to_vec();
            frame.iter_mut().step_by(3).for_each(|v| *v += size);
            let result = step(&model, &state, &frame).expect("step").result;
            (result.fault_score, result.statistic.expect("a raw statistic"))
        })
        .unzip();
    assert!(scores.windows(2).all(|w| w[0] < w[1]), "scores do not rank the faults: {scores:?}");
    assert!(statistics.windows(2).all(|w| w[0] < w[1]), "{statistics:?}");
    assert!(scores[1] > 0.99 && scores[5] < 1.0, "{scores:?}");
}

#[test]
fn rows_in_no_order_expect_their_medoid_and_a_time_series_keeps_its_prediction_net() {
    use rand::Rng;
    let budget = Budget { max_epochs: 60, medoid_if_unpredictable: true, ..Budget::new(5) };
    // Independent draws around one shape: the previous row says nothing about the next.
    let mut rng = expectd::net::rng_from_seed(5);
    let unordered = ndarray::Array2::from_shape_fn((400, 16), |(_, j)| (j as f32 * 0.3).sin() + rng.random::<f32>() - 0.5);
    let net = fit_predictor(unordered.view(), None, &budget).expect("predictor");
    let (a, b) = (net.forward(unordered.row(0)), net.forward(unordered.row(1)));
    assert!((&a - &b).mapv(f32::abs).sum() < 1e-5, "the expectation depends on the previous row");
    // It is one of the rows, the one with the smallest summed distance to the others.
    let total =
        |r: ndarray::ArrayView1<f32>| -> f32 { unordered.outer_iter().map(|o| (&o - &r).mapv(|d| d * d).sum().sqrt()).sum() };
    let nearest = unordered.outer_iter().min_by(|x, y| (x - &a).mapv(f32::abs).sum().total_cmp(&(y - &a).mapv(f32::abs).sum()));
    let nearest = nearest.expect("rows");
    assert!((&nearest - &a).mapv(f32::abs).sum() < 1e-4, "not a row of the data");
    assert!(unordered.outer_iter().all(|r| total(r) >= total(nearest) - 1e-2), "not the medoid");
    // Slow latent factors: the previous row predicts the next better than the mean does.
    let series = stationary_stream(400, 5);
    let net = fit_predictor(series.view(), None, &budget).expect("predictor");
    let gap = (&net.forward(series.row(0)) - &net.forward(series.row(200))).mapv(f32::abs).sum();
    assert!(gap > 0.1, "the expectation does not depend on the previous row ({gap})");
}

fn expectd() -> Command {
    Command::new(env!("CARGO_BIN_EXE_expectd"))
}

#[test]
fn train_trace_then_score_runs_every_row_in_order() {
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("stream.csv");
    let rows = normal_traces(400, 3);
    let text: String = rows.outer_iter().map(|r| r.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(",") + "\n").collect();
    std::fs::write(&data, text).expect("write");
    let model = dir.path().join("trace.model");
    let out = expectd().args(["train", "trace", "--data"]).arg(&data).arg("--out").arg(&model).output().expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = expectd().args(["score", "--csv", "--model"]).arg(&model).arg("--data").arg(&data).output().expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), rows.nrows() + 1);
    assert!(lines[0].starts_with("row,"));
    let column = |k: usize| -> Vec<f32> {
        lines[1..].iter().map(|l| l.split(',').nth(k).and_then(|s| s.parse().ok()).expect("a number")).collect()
    };
    assert!(lines[0].starts_with("row,key,label,fault_score,statistic,"));
    assert!(column(3).iter().all(|s| (0.0..=1.0).contains(s)));
    assert!(column(4).iter().all(|s| *s >= 0.0), "the raw statistic of every row");

    // The same rows with a label first, scored without --label-column: the error names the flag.
    let labelled: String = rows
        .outer_iter()
        .map(|r| std::iter::once("1".to_string()).chain(r.iter().map(|v| v.to_string())).collect::<Vec<_>>().join(",") + "\n")
        .collect();
    std::fs::write(&data, labelled).expect("write");
    let out = expectd().args(["score", "--model"]).arg(&model).arg("--data").arg(&data).output().expect("runs");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--label-column first"), "{}", String::from_utf8_lossy(&out.stderr));
    // A row of the wrong width is a clear error.
    std::fs::write(&data, "1,2,3\n4,5,6\n").expect("write");
    let out = expectd().args(["score", "--model"]).arg(&model).arg("--data").arg(&data).output().expect("runs");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("values"));
}

fn shared_data(rel: &str) -> Option<PathBuf> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data").join(rel);
    if path.exists() {
        Some(path)
    } else {
        eprintln!("skipping: {} is absent", path.display());
        None
    }
}

#[test]
fn ucr_wafer_labelled_eval_prints_every_method() {
    let Some(path) = shared_data("ucr-wafer/Wafer_TRAIN.tsv") else { return };
    let out = expectd().args(["eval", "wafer", "--json", "--train"]).arg(&path).output().expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["task"], "wafer");
    for m in ["expectation", "perceptron", "no_state", "last_good", "nearest_neighbour"] {
        let d = v["methods"][m]["detection"].as_f64().expect("detection");
        assert!((0.0..=1.0).contains(&d), "{m}");
    }
    assert!(v["methods"]["expectation"]["detection"].as_f64().unwrap_or(0.0) > 0.8);
    // The development split: the first 700 rows, their last 30% as the test.
    let out = expectd().args(["eval", "wafer", "--json", "--first-rows", "700", "--train"]).arg(&path).output().expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!((v["train_rows"].as_u64(), v["test_rows"].as_u64()), (Some(490), Some(210)));
}

#[test]
fn tep_reads_the_transposed_normal_file_and_scores_each_fault() {
    let Some(dir) = shared_data("tep") else { return };
    let out = expectd().args(["eval", "wafer", "--json", "--tep"]).arg(&dir).output().expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let faults = v["faults"].as_array().expect("faults");
    assert_eq!(faults.len(), 21);
    // Fault 1 (a step in the A/C feed ratio) is caught by every method.
    assert!(faults[0]["expectation"].as_f64().unwrap_or(0.0) > 0.9);
    assert!(v["normal_held_out"]["expectation"].as_f64().unwrap_or(1.0) < 0.1);
}

/// Traces that step up at sample 20 (a phase start), some with a bump later on (the fault);
/// `step_at` moves the step.
fn stepped_traces(rows: usize, step_at: &[usize], seed: u64) -> (ndarray::Array2<f32>, Vec<Option<usize>>) {
    use rand::Rng;
    let mut rng = expectd::net::rng_from_seed(seed);
    let labels: Vec<Option<usize>> = (0..rows).map(|i| (i % 4 == 0).then_some(0)).collect();
    let mut traces = ndarray::Array2::zeros((rows, 64));
    for (i, mut row) in traces.outer_iter_mut().enumerate() {
        let step = step_at[i % step_at.len()];
        let bump = 36 + rng.random_range(0..16);
        for (t, v) in row.iter_mut().enumerate() {
            let bumped = labels[i].is_some() && (bump..bump + 4).contains(&t);
            *v = f32::from(t >= step) + if bumped { 0.6 } else { 0.0 } + 0.02 * (rng.random::<f32>() - 0.5);
        }
    }
    (traces, labels)
}

#[test]
fn jittered_copies_teach_a_classifier_that_a_phase_may_start_a_sample_early_or_late() {
    use expectd::tasks::wafer::baselines::TraceClassifier;
    let (train, labels) = stepped_traces(400, &[20], 11);
    // The test rows' phases start a sample early or late, which no training row does.
    let (test, truth) = stepped_traces(400, &[19, 21], 12);
    let judged = |copies: usize| {
        let budget = Budget { max_epochs: 60, jittered_copies: copies, ..Budget::new(3) };
        let judged = TraceClassifier::fit(train.view(), &labels, 1, Some(8), &budget).expect("fit").judge(test.view());
        let flagged = |fault: bool| {
            let rows: Vec<usize> = (0..truth.len()).filter(|&i| truth[i].is_some() == fault).collect();
            rows.iter().filter(|&&i| judged[i].is_some()).count() as f32 / rows.len() as f32
        };
        (flagged(true), flagged(false))
    };
    let (detected, false_alarms) = judged(2);
    assert!(detected > 0.95 && false_alarms < 0.05, "with copies: {detected} detected, {false_alarms} false");
    // Without them the same classifier takes most of the moved normal rows for faults.
    let (_, false_alarms) = judged(0);
    assert!(false_alarms > 0.5, "without copies: {false_alarms} false");
}

#[test]
fn score_into_a_closed_pipe_stops_quietly() {
    use std::process::Stdio;
    let dir = tempfile::tempdir().expect("tempdir");
    let rows = normal_traces(300, 5);
    let csv = |r: ndarray::ArrayView2<f32>| -> String {
        r.outer_iter().map(|r| r.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(",") + "\n").collect()
    };
    let (train, data) = (dir.path().join("train.csv"), dir.path().join("long.csv"));
    std::fs::write(&train, csv(rows.view())).expect("write");
    // Far more output than a pipe buffers, so the writes must meet the closed end.
    std::fs::write(&data, csv(rows.view()).repeat(20)).expect("write");
    let model = dir.path().join("trace.model");
    let out = expectd().args(["train", "trace", "--data"]).arg(&train).arg("--out").arg(&model).output().expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // As `expectd score ... | head -0`: the reader is gone before the first line.
    let mut child = expectd()
        .args(["score", "--csv", "--model"])
        .arg(&model)
        .arg("--data")
        .arg(&data)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawns");
    drop(child.stdout.take());
    let out = child.wait_with_output().expect("exits");
    assert!(out.status.success(), "exit {:?}: {}", out.status, String::from_utf8_lossy(&out.stderr));
    assert!(out.stderr.is_empty(), "stderr: {}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn validation_is_refused_for_an_unlabelled_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("stream.csv");
    std::fs::write(&data, "1,2,3\n2,3,4\n3,4,5\n4,5,6\n").expect("write");
    let out = expectd()
        .args(["train", "trace", "--validation", "0.2", "--data"])
        .arg(&data)
        .arg("--out")
        .arg(dir.path().join("m.model"))
        .output()
        .expect("runs");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--validation"), "{}", String::from_utf8_lossy(&out.stderr));
}

/// `eval wafer --nab` on a made-up NAB folder: a file too short to train on is named with the
/// reason, not skipped in silence, and the rest are scored.
#[test]
fn nab_scores_every_file_or_says_why_not() {
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::create_dir_all(dir.path().join("data/g")).expect("dir");
    std::fs::create_dir_all(dir.path().join("labels")).expect("dir");
    let stamp = |i: usize| format!("2020-01-{:02} {:02}:{:02}:00", 1 + i / 1440, (i / 60) % 24, i % 60);
    let write = |name: &str, n: usize| {
        let text: String = std::iter::once("timestamp,value\n".to_string())
            .chain((0..n).map(|i| format!("{},{}\n", stamp(i), (i as f32 * 0.2).sin() + if i == 1500 { 5.0 } else { 0.0 })))
            .collect();
        std::fs::write(dir.path().join("data/g").join(name), text).expect("data");
    };
    write("long.csv", 2000);
    write("short.csv", 60);
    let windows = serde_json::json!({
        "g/long.csv": [[stamp(1450) + ".000000", stamp(1550) + ".000000"]],
        "g/short.csv": [[stamp(50) + ".000000", stamp(55) + ".000000"]],
    });
    std::fs::write(dir.path().join("labels/combined_windows.json"), windows.to_string()).expect("labels");
    let out = expectd().args(["eval", "wafer", "--json", "--nab"]).arg(dir.path()).output().expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!((v["files"].as_u64(), v["windows"].as_u64()), (Some(2), Some(2)));
    let unscored = v["unscored"].as_array().expect("unscored");
    assert_eq!(unscored.len(), 1, "{unscored:?}");
    assert_eq!(unscored[0]["file"], "g/short.csv");
    assert!(!unscored[0]["reason"].as_str().unwrap_or("").is_empty());
    assert!(String::from_utf8_lossy(&out.stderr).contains("g/short.csv: not scored"));
    let expectd = v["detectors"].as_array().and_then(|d| d.iter().find(|d| d["detector"] == "expectd")).expect("expectd");
    assert!(expectd["windows_hit"].as_u64().is_some_and(|h| h >= 1), "the spike's window: {expectd}");
}
