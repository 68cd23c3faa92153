//! `eval wafer --nab DIR`: NAB streams measured NAB's way. Per file, an unlabelled model trains on
//! the probationary records only (NAB's min(15%, 750)), then the whole file runs through it as
//! one stream, one score per record: the fault score of the window of `--window` values that
//! ends at the record (records before the first full window score 0). Every file is scored, or
//! named with the reason it could not be; the published detectors' results in `DIR/results` are
//! scored beside expectd by the same scorer ([`super::nab_score`]) in the same run.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;

use serde_json::{json, Value};

use super::eval::run_stream;
use super::nab_score::{probation, Corpus, DetectorScore, NabFile};
use super::train::{choose_window, unsupervised_model, Budget};
use super::EvalArgs;
use crate::dataset::{read_table, sliding_windows, TableLayout};
use crate::report::print_json;
use crate::tasks::TaskError;

/// One NAB data file: its scoring and its values.
struct Stream {
    file: NabFile,
    timestamps: Vec<String>,
    values: Vec<f32>,
}

/// A detector's line: its score at its best threshold, the false positives it makes at that
/// threshold in the groups without windows, and its leave-one-file-out score.
struct Line {
    name: String,
    score: DetectorScore,
    quiet_false_positives: usize,
    leave_one_out: f64,
}

impl Line {
    fn new(name: String, corpus: &Corpus, quiet: &Corpus, scores: &[Vec<f64>], quiet_scores: &[Vec<f64>]) -> Self {
        let score = corpus.score(scores);
        let quiet_false_positives = quiet.score_with(quiet_scores, score.threshold).false_positives;
        Line { name, leave_one_out: corpus.leave_one_out(scores), score, quiet_false_positives }
    }
}

pub fn nab(dir: &Path, args: &EvalArgs) -> Result<(), TaskError> {
    if args.window.is_some_and(|w| w < 2) {
        return Err(TaskError::argument("--window", "at least 2"));
    }
    let windows = read_windows(&dir.join("labels").join("combined_windows.json"))?;
    let streams = read_streams(&dir.join("data"), &windows)?;
    // Groups with anomaly windows are scored together (one threshold per detector); a group
    // without any (artificialNoAnomaly) only counts its false positives at that threshold.
    let mut windows_per_group: BTreeMap<&str, usize> = BTreeMap::new();
    for s in &streams {
        *windows_per_group.entry(s.file.group.as_str()).or_default() += s.file.windows();
    }
    let (scored, quiet): (Vec<&Stream>, Vec<&Stream>) =
        streams.iter().partition(|s| windows_per_group[s.file.group.as_str()] > 0);
    if scored.is_empty() {
        return Err(TaskError::Missing { path: dir.join("data").display().to_string(), what: "NAB files with anomaly windows" });
    }
    let corpus = Corpus::new(scored.iter().map(|s| s.file.clone()).collect());
    let quiet_corpus = Corpus::new(quiet.iter().map(|s| s.file.clone()).collect());
    let mut lines = Vec::new();
    let mut unscored = Vec::new();
    let mut windows_used = BTreeMap::new();
    let mut expectd = |stream: &Stream| -> Vec<f64> {
        match expectd_scores(&stream.values, args) {
            Ok((scores, w)) => {
                windows_used.insert(stream.file.name.clone(), w);
                scores
            }
            Err(e) => {
                eprintln!("{}: not scored by expectd ({e}); its records score 0", stream.file.name);
                unscored.push(json!({"file": stream.file.name, "reason": e.to_string()}));
                vec![0.0; stream.values.len()]
            }
        }
    };
    let mine: Vec<Vec<f64>> = scored.iter().map(|&s| expectd(s)).collect();
    let mine_quiet: Vec<Vec<f64>> = quiet.iter().map(|&s| expectd(s)).collect();
    if let Some(out) = &args.nab_results {
        for (stream, scores) in scored.iter().chain(&quiet).zip(mine.iter().chain(&mine_quiet)) {
            write_results(out, stream, scores)?;
        }
    }
    lines.push(Line::new("expectd".into(), &corpus, &quiet_corpus, &mine, &mine_quiet));
    for name in published_detectors(&dir.join("results")) {
        let root = dir.join("results").join(&name);
        let read = |files: &[&Stream]| files.iter().map(|s| published_scores(&root, &name, s)).collect::<Result<Vec<_>, _>>();
        match (read(&scored), read(&quiet)) {
            (Ok(theirs), Ok(theirs_quiet)) => lines.push(Line::new(name, &corpus, &quiet_corpus, &theirs, &theirs_quiet)),
            (Err(reason), _) | (_, Err(reason)) => eprintln!("{name}: not compared ({reason})"),
        }
    }
    lines.sort_by(|a, b| b.score.normalised.total_cmp(&a.score.normalised));
    report(&corpus, &quiet_corpus, &lines, (&windows_used, &unscored), args);
    Ok(())
}

fn bad(path: &Path, reason: impl Into<String>) -> TaskError {
    TaskError::BadLabels { path: path.display().to_string(), reason: reason.into() }
}

/// `combined_windows.json`: per `group/file.csv`, its `[start, end]` windows.
fn read_windows(path: &Path) -> Result<BTreeMap<String, Vec<(String, String)>>, TaskError> {
    let text = std::fs::read_to_string(path)
        .map_err(|_| TaskError::Missing { path: path.display().to_string(), what: "NAB anomaly windows" })?;
    let windows: BTreeMap<String, Vec<Vec<String>>> = serde_json::from_str(&text).map_err(|e| bad(path, e.to_string()))?;
    windows
        .into_iter()
        .map(|(file, spans)| {
            let spans = spans
                .into_iter()
                .map(|w| match <[String; 2]>::try_from(w) {
                    Ok([start, end]) => Ok((start, end)),
                    Err(_) => Err(bad(path, format!("{file}: a window is not [start, end]"))),
                })
                .collect::<Result<Vec<_>, _>>()?;
            Ok((file, spans))
        })
        .collect()
}

/// Every `group/file.csv` under `data`, in name order; each must have an entry in the windows.
fn read_streams(data: &Path, windows: &BTreeMap<String, Vec<(String, String)>>) -> Result<Vec<Stream>, TaskError> {
    let missing = || TaskError::Missing { path: data.display().to_string(), what: "NAB streams (DIR/data/GROUP/FILE.csv)" };
    let sorted = |dir: &Path| -> Vec<std::path::PathBuf> {
        let mut paths: Vec<_> = std::fs::read_dir(dir).map(|d| d.flatten().map(|e| e.path()).collect()).unwrap_or_default();
        paths.sort();
        paths
    };
    let mut streams = Vec::new();
    let mut first_window = 0;
    for group in sorted(data).into_iter().filter(|p| p.is_dir()) {
        for path in sorted(&group).into_iter().filter(|p| p.extension().is_some_and(|e| e == "csv")) {
            let name = format!("{}/{}", file_name(&group), file_name(&path));
            let spans = windows.get(&name).ok_or_else(|| bad(&path, format!("{name} has no entry in combined_windows.json")))?;
            let table = read_table(&path, &TableLayout::default())?;
            let Some(timestamps) = table.keys.as_deref() else {
                return Err(bad(&path, "its lines do not start with a timestamp"));
            };
            if table.width() != 1 {
                return Err(TaskError::Width {
                    what: format!("the records of {}", path.display()),
                    expected: 1,
                    got: table.width(),
                });
            }
            let file = NabFile::new(&name, timestamps, spans, first_window)?;
            first_window += file.windows();
            let values = table.rows.iter().map(|r| r[0]).collect();
            streams.push(Stream { file, timestamps: timestamps.to_vec(), values });
        }
    }
    if streams.is_empty() {
        return Err(missing());
    }
    Ok(streams)
}

fn file_name(path: &Path) -> String {
    path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
}

/// expectd's score of each record, and the window it used: a model trained on the windows
/// within the probation (of `--window` values, or of the length [`choose_window`] finds in the
/// probation), then the whole stream stepped through it.
fn expectd_scores(values: &[f32], args: &EvalArgs) -> Result<(Vec<f64>, usize), TaskError> {
    let budget = Budget { sliding: true, ..args.nets.trace_budget(args.seed) };
    let on_probation = &values[..probation(values.len())];
    let w = match args.window {
        Some(w) => w,
        None => choose_window(on_probation, &budget)?,
    };
    let rows = sliding_windows(values, w);
    let trained = (on_probation.len() + 1).saturating_sub(w).min(rows.nrows());
    let model = unsupervised_model("nab", rows.slice(ndarray::s![..trained, ..]), &budget)?;
    let verdicts = run_stream(&model, rows.view(), 0.0)?;
    let mut scores = vec![0.0; w - 1];
    scores.extend(verdicts.iter().map(|v| f64::from(v.fault_score)));
    Ok((scores, w))
}

/// One file's scores as NAB's results (`timestamp,value,anomaly_score` under
/// `OUT/expectd/GROUP/expectd_FILE.csv`).
fn write_results(out: &Path, stream: &Stream, scores: &[f64]) -> Result<(), TaskError> {
    let (group, file) = stream.file.name.split_once('/').unwrap_or(("", stream.file.name.as_str()));
    let dir = out.join("expectd").join(group);
    let path = dir.join(format!("expectd_{file}"));
    let failed = |e| TaskError::Output(crate::report::OutputError::new(&path, e));
    std::fs::create_dir_all(&dir).map_err(failed)?;
    let mut text = String::from("timestamp,value,anomaly_score\n");
    for ((t, v), s) in stream.timestamps.iter().zip(&stream.values).zip(scores) {
        text.push_str(&format!("{t},{v},{s}\n"));
    }
    std::fs::write(&path, text).map_err(failed)
}

/// Detector folders under `results`, in name order (none when it is absent).
fn published_detectors(results: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(results)
        .map(|d| d.flatten().filter(|e| e.path().is_dir()).map(|e| e.file_name().to_string_lossy().into_owned()).collect())
        .unwrap_or_default();
    names.sort();
    names
}

/// A published detector's `anomaly_score` column for a file (NAB's results layout,
/// `DETECTOR/GROUP/DETECTOR_FILE.csv`, or gzipped), one per record.
fn published_scores(root: &Path, detector: &str, stream: &Stream) -> Result<Vec<f64>, String> {
    let (group, file) = stream.file.name.split_once('/').unwrap_or(("", stream.file.name.as_str()));
    let plain = root.join(group).join(format!("{detector}_{file}"));
    let gz = plain.with_extension("csv.gz");
    let text = if plain.is_file() {
        std::fs::read_to_string(&plain).map_err(|e| format!("{}: {e}", plain.display()))?
    } else {
        let f = std::fs::File::open(&gz).map_err(|_| format!("missing {}", plain.display()))?;
        let mut text = String::new();
        flate2::read::GzDecoder::new(f).read_to_string(&mut text).map_err(|e| format!("{}: {e}", gz.display()))?;
        text
    };
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').map(str::trim).collect();
    let column = header
        .iter()
        .position(|h| *h == "anomaly_score")
        .ok_or_else(|| format!("{}: no anomaly_score column", plain.display()))?;
    let scores = lines
        .map(|l| l.split(',').nth(column).and_then(|v| v.trim().parse::<f64>().ok()).filter(|v| !v.is_nan()))
        .collect::<Option<Vec<f64>>>()
        .ok_or_else(|| format!("{}: an anomaly_score that is not a number", plain.display()))?;
    if scores.len() != stream.values.len() {
        return Err(format!("{}: {} scores for {} records", plain.display(), scores.len(), stream.values.len()));
    }
    Ok(scores)
}

fn report(
    corpus: &Corpus,
    quiet: &Corpus,
    lines: &[Line],
    (windows, unscored): (&BTreeMap<String, usize>, &[Value]),
    args: &EvalArgs,
) {
    let groups: Vec<String> =
        corpus.files().iter().map(|f| f.group.clone()).collect::<std::collections::BTreeSet<_>>().into_iter().collect();
    let quiet_groups: Vec<String> =
        quiet.files().iter().map(|f| f.group.clone()).collect::<std::collections::BTreeSet<_>>().into_iter().collect();
    if args.json {
        let rows: Vec<Value> = lines
            .iter()
            .map(|l| {
                let s = &l.score;
                let per_group: serde_json::Map<String, Value> =
                    s.groups.iter().map(|(g, (score, fp))| (g.clone(), json!({"score": score, "false_positives": fp}))).collect();
                json!({"detector": l.name, "score": s.normalised, "leave_one_out": l.leave_one_out, "threshold": s.threshold,
                       "raw": s.raw, "windows_hit": s.hit, "false_positives": s.false_positives, "groups": per_group,
                       "no_anomaly_false_positives": l.quiet_false_positives})
            })
            .collect();
        print_json(&json!({
            "task": "wafer", "data": "nab", "profile": "standard", "window": args.window, "windows_used": windows,
            "smoothing": args.nets.smoothing, "memory": args.nets.memory,
            "groups": groups, "files": corpus.files().len(), "windows": corpus.windows(),
            "no_anomaly_groups": quiet_groups, "no_anomaly_files": quiet.files().len(),
            "detectors": rows, "unscored": unscored,
        }));
        return;
    }
    let window = args.window.map_or("chosen per file".to_string(), |w| format!("{w} values"));
    println!(
        "NAB standard profile on {} ({} files, {} windows), one threshold per detector; expectd: window {window}, \
         smoothing {}, memory {}",
        groups.join(" + "),
        corpus.files().len(),
        corpus.windows(),
        args.nets.smoothing,
        args.nets.memory
    );
    let quiet_head = if quiet_groups.is_empty() { String::new() } else { format!(" {:>12}", "FP in no-anomaly") };
    print!("{:<18} {:>8} {:>8} {:>10} {:>8} {:>6}", "detector", "score", "LOO", "threshold", "hit", "FP");
    groups.iter().for_each(|g| print!(" {g:>22}"));
    println!("{quiet_head}");
    for l in lines {
        let s = &l.score;
        let threshold = s.threshold.map_or("none".to_string(), |t| format!("{t:.6}"));
        let hit = format!("{}/{}", s.hit, corpus.windows());
        print!("{:<18} {:>8.2} {:>8.2} {threshold:>10} {hit:>8} {:>6}", l.name, s.normalised, l.leave_one_out, s.false_positives);
        for g in &groups {
            print!(" {:>22}", s.groups.get(g).and_then(|g| g.0).map_or("-".to_string(), |v| format!("{v:.1}")));
        }
        if quiet_groups.is_empty() {
            println!();
        } else {
            println!(" {:>16}", l.quiet_false_positives);
        }
    }
    println!("LOO: leave-one-file-out, each file at the threshold best on the others");
    if args.window.is_none() {
        let chosen: Vec<String> = windows.iter().map(|(f, w)| format!("{} {w}", f.rsplit('/').next().unwrap_or(f))).collect();
        println!("expectd's windows: {}", chosen.join(", "));
    }
    for u in unscored {
        println!("not scored by expectd: {} ({})", u["file"].as_str().unwrap_or(""), u["reason"].as_str().unwrap_or(""));
    }
    if !quiet_groups.is_empty() {
        println!(
            "FP in no-anomaly: detections after the probation in {} ({} files), at each detector's threshold",
            quiet_groups.join(", "),
            quiet.files().len()
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    /// `../shared` beside the repository (absent on a machine without the data).
    fn shared() -> Option<PathBuf> {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared");
        let ok = root.join("tools/nab_score.py").is_file()
            && std::process::Command::new("python3").arg("--version").output().is_ok_and(|o| o.status.success());
        if !ok {
            eprintln!("skipped: ../shared/tools/nab_score.py or python3 is absent");
        }
        ok.then_some(root)
    }

    /// The reference scorer's JSON for `detectors` on `data` (with `results`), `groups` only.
    fn reference(shared: &Path, data: &Path, results: &Path, groups: &[&str], detectors: &[String]) -> Value {
        let out = tempfile::NamedTempFile::new().expect("temp file");
        let status = std::process::Command::new("python3")
            .arg(shared.join("tools/nab_score.py"))
            .arg(data.join("labels/combined_windows.json"))
            .arg(data.join("data"))
            .arg(results)
            .args(["--groups", &groups.join(","), "--detectors", &detectors.join(","), "--json"])
            .arg(out.path())
            .stdout(std::process::Stdio::null())
            .status()
            .expect("python3 runs");
        assert!(status.success(), "nab_score.py failed");
        serde_json::from_str(&std::fs::read_to_string(out.path()).expect("json written")).expect("json")
    }

    /// Ours against the reference for every detector under `results`: threshold, windows hit,
    /// false positives, the normalised score and each group's.
    fn agree(shared: &Path, data: &Path, results: &Path, groups: &[&str]) {
        let windows = read_windows(&data.join("labels/combined_windows.json")).expect("windows");
        let streams: Vec<Stream> = read_streams(&data.join("data"), &windows)
            .expect("streams")
            .into_iter()
            .filter(|s| groups.contains(&s.file.group.as_str()))
            .collect();
        let corpus = Corpus::new(streams.iter().map(|s| s.file.clone()).collect());
        let detectors = published_detectors(results);
        assert!(!detectors.is_empty());
        let theirs = reference(shared, data, results, groups, &detectors);
        for name in &detectors {
            let root = results.join(name);
            let scores: Vec<Vec<f64>> = streams.iter().map(|s| published_scores(&root, name, s).expect("scores")).collect();
            let ours = corpus.score(&scores);
            let want = &theirs[name.as_str()];
            let close = |a: f64, b: &Value| (a - b.as_f64().expect("number")).abs() < 1e-9;
            assert!(
                close(ours.threshold.unwrap_or(1.1), &want["threshold"]),
                "{name}: threshold {:?} vs {}",
                ours.threshold,
                want["threshold"]
            );
            assert!(close(ours.normalised, &want["score"]), "{name}: score {} vs {}", ours.normalised, want["score"]);
            assert!(close(ours.raw, &want["raw"]), "{name}: raw");
            assert_eq!(ours.hit as u64, want["hit"].as_u64().expect("hit"), "{name}: windows hit");
            assert_eq!(ours.false_positives as u64, want["fp"].as_u64().expect("fp"), "{name}: false positives");
            for g in groups {
                let ours = ours.groups[*g].0.expect("a group with windows");
                assert!(close(ours, &want["groups"][*g]), "{name}: group {g}");
            }
        }
    }

    #[test]
    fn the_published_detectors_score_as_the_reference_scorer_scores_them() {
        let Some(shared) = shared() else { return };
        let nab = shared.join("data/nab");
        if !nab.join("results").is_dir() {
            eprintln!("skipped: ../shared/data/nab is absent");
            return;
        }
        agree(&shared, &nab, &nab.join("results"), &["artificialWithAnomaly", "realKnownCause"]);
    }

    /// A made-up corpus of edge cases (a window at the very start, windows back to back, a file
    /// without windows (which NaN-free JSON keeps inside a group with some), scores with many ties, detections in the probation), scored by both.
    #[test]
    fn made_up_scores_with_ties_score_as_the_reference_scorer_scores_them() {
        use rand::Rng;
        let Some(shared) = shared() else { return };
        let dir = tempfile::tempdir().expect("temp dir");
        let stamp = |i: usize| format!("2020-01-{:02} {:02}:{:02}:00", 1 + i / 1440, (i / 60) % 24, i % 60);
        // Per file: its name, its records and its windows (first and last record).
        type Made<'a> = (&'a str, usize, &'a [(usize, usize)]);
        let files: [Made; 5] = [
            ("a/one.csv", 400, &[(100, 139), (140, 150), (300, 320)]),
            ("a/none.csv", 300, &[]),
            ("a/early.csv", 200, &[(0, 20), (150, 160)]),
            ("b/two.csv", 250, &[(40, 45)]),
            ("b/three.csv", 6000, &[(800, 1000), (5990, 5999)]),
        ];
        let mut windows = serde_json::Map::new();
        let mut rng = crate::net::rng_from_seed(3);
        for (name, n, spans) in files {
            let (group, file) = name.split_once('/').expect("group/file");
            std::fs::create_dir_all(dir.path().join("data").join(group)).expect("dir");
            let text: String =
                std::iter::once("timestamp,value\n".to_string()).chain((0..n).map(|i| format!("{},{i}\n", stamp(i)))).collect();
            std::fs::write(dir.path().join("data").join(name), text).expect("data");
            windows.insert(
                name.into(),
                json!(spans.iter().map(|&(a, b)| [stamp(a) + ".000000", stamp(b) + ".000000"]).collect::<Vec<_>>()),
            );
            for (detector, levels) in [("coarse", 4u32), ("fine", 1000)] {
                let out = dir.path().join("results").join(detector).join(group);
                std::fs::create_dir_all(&out).expect("dir");
                let scores: String = std::iter::once("timestamp,value,anomaly_score\n".to_string())
                    .chain((0..n).map(|i| {
                        let inside = spans.iter().any(|&(a, b)| (a..=b).contains(&i));
                        let level = rng.random_range(0..levels) + u32::from(inside) * levels / 2;
                        format!("{},{i},{}\n", stamp(i), f64::from(level.min(levels - 1)) / f64::from(levels))
                    }))
                    .collect();
                std::fs::write(out.join(format!("{detector}_{file}")), scores).expect("results");
            }
        }
        std::fs::create_dir_all(dir.path().join("labels")).expect("dir");
        std::fs::write(dir.path().join("labels/combined_windows.json"), Value::Object(windows).to_string()).expect("labels");
        agree(&shared, dir.path(), &dir.path().join("results"), &["a", "b"]);
    }
}
