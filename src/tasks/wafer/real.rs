//! Data nobody here generated: the UCR Wafer archive (labelled), the Tennessee Eastman process
//! (unsupervised, beside PCA's T² and SPE); NAB streams are `nab.rs`'s.

use std::path::Path;

use ndarray::{s, ArrayView2, Axis};
use serde_json::{json, Value};

use super::baselines::Pca;
use super::eval::{compare, methods_json, print_table, run_stream, Operating};
use super::train::unsupervised_model;
use super::{fault_labels, rows_array, split_tail, EvalArgs};
use crate::dataset::{read_table, TableLayout};
use crate::filter::Calibration;
use crate::report::print_json;
use crate::tasks::TaskError;

fn missing(path: &Path, what: &'static str) -> TaskError {
    TaskError::Missing { path: path.display().to_string(), what }
}

/// A labelled trace file (label first): train on it and test on `test`, or on its last
/// `--holdout` share when there is no test file. Adds 1-NN Euclidean.
pub fn labelled(train_path: &Path, test_path: Option<&Path>, args: &EvalArgs) -> Result<(), TaskError> {
    if !train_path.is_file() {
        return Err(missing(train_path, "the labelled training file"));
    }
    let layout = TableLayout { label_first: true, ..Default::default() };
    let train_table = read_table(train_path, &layout)?;
    let mut train_rows = rows_array(&train_table)?;
    let mut train_labels = train_table.labels.clone().unwrap_or_default();
    if let Some(n) = args.first_rows {
        if !(10..=train_rows.nrows()).contains(&n) {
            return Err(TaskError::argument("--first-rows", format!("in [10, {}]", train_rows.nrows())));
        }
        train_rows = train_rows.slice(s![..n, ..]).to_owned();
        train_labels.truncate(n);
    }
    let (rows, labels, test_rows, test_labels) = match test_path {
        Some(p) => {
            let t = read_table(p, &layout)?;
            (train_rows, train_labels, rows_array(&t)?, t.labels.unwrap_or_default())
        }
        None => {
            if !(0.05..=0.9).contains(&args.holdout) {
                return Err(TaskError::argument("--holdout", "in [0.05, 0.9]"));
            }
            let split = train_rows.nrows() - (train_rows.nrows() as f32 * args.holdout).round() as usize;
            (
                train_rows.slice(s![..split, ..]).to_owned(),
                train_labels[..split].to_vec(),
                train_rows.slice(s![split.., ..]).to_owned(),
                train_labels[split..].to_vec(),
            )
        }
    };
    if test_rows.ncols() != rows.ncols() {
        return Err(TaskError::Width { what: "test rows".into(), expected: rows.ncols(), got: test_rows.ncols() });
    }
    let all: Vec<String> = labels.iter().chain(&test_labels).cloned().collect();
    let (_, types) = fault_labels(&all, &args.normal_label);
    let index = |l: &[String]| -> Vec<Option<usize>> { l.iter().map(|x| types.iter().position(|t| t == x)).collect() };
    let (train_truth, test_truth) = (index(&labels), index(&test_labels));
    if types.is_empty() || train_truth.iter().all(Option::is_none) {
        return Err(TaskError::NoFaultLabel { normal: args.normal_label.clone() });
    }
    let budget = args.nets.trace_budget(args.seed);
    let split = split_tail(rows.nrows(), args.validation)?;
    let (fit_rows, validation) = rows.view().split_at(Axis(0), split);
    let (fit_truth, validation_truth) = train_truth.split_at(split);
    let operating =
        Operating { validation: (validation, validation_truth), false_alarm: args.operating_rate(super::LABELLED_FALSE_ALARM)? };
    let (methods, _) =
        compare("trace", (fit_rows, fit_truth), operating, (test_rows.view(), &test_truth), &types, &budget, true)?;
    if args.json {
        print_json(&json!({
            "task": "wafer",
            "data": train_path.display().to_string(),
            "test": test_path.map_or_else(
                || {
                    let rows = args.first_rows.map_or_else(String::new, |n| format!(" of its first {n} rows"));
                    format!("last {:.0}%{rows} of the training file", 100.0 * args.holdout)
                },
                |p| p.display().to_string()
            ),
            "train_rows": rows.nrows(),
            "test_rows": test_rows.nrows(),
            "normal_label": args.normal_label,
            "fault_types": types,
            "methods": methods_json(&methods),
        }));
    } else {
        print_table(
            &format!("{} ({} training rows, {} test rows)", train_path.display(), rows.nrows(), test_rows.nrows()),
            &methods,
        );
    }
    Ok(())
}

/// Rows of `d00.dat` (500) used to train the TEP model and PCA, to calibrate both (the last
/// quarter of these), and then held out as normal test data.
const TEP_FIT_ROWS: usize = 400;

/// Tennessee Eastman: train unsupervised on normal operation, then per fault file the share of
/// samples flagged at a 99% limit by expectd, PCA T² and PCA SPE. Limits are the empirical
/// 99th percentiles on the same held-out normal samples for all three.
pub fn tep(dir: &Path, args: &EvalArgs) -> Result<(), TaskError> {
    let normal_path = dir.join("d00.dat");
    if !normal_path.is_file() {
        return Err(missing(&normal_path, "TEP normal operation"));
    }
    let normal = rows_array(&read_table(&normal_path, &TableLayout { transpose: true, ..Default::default() })?)?;
    if normal.nrows() <= TEP_FIT_ROWS {
        let what = format!("samples in {}", normal_path.display());
        return Err(TaskError::TooFew { what, need: TEP_FIT_ROWS + 1, got: normal.nrows() });
    }
    let fit_rows = normal.slice(s![..TEP_FIT_ROWS, ..]);
    let model = unsupervised_model("tep", fit_rows, &args.nets.trace_budget(args.seed))?;
    let calibration_from = TEP_FIT_ROWS - (TEP_FIT_ROWS as f32 * super::train::CALIBRATION_SHARE).round() as usize;
    let pca = Pca::fit(normal.slice(s![..calibration_from, ..]))?;
    let pca_stats = |rows: ArrayView2<f32>| -> (Vec<f32>, Vec<f32>) { rows.outer_iter().map(|x| pca.statistics(x)).unzip() };
    let (t2_normal, spe_normal) = pca_stats(normal.slice(s![calibration_from..TEP_FIT_ROWS, ..]));
    let limits = (Calibration::from_normal(t2_normal), Calibration::from_normal(spe_normal));
    let (Some(t2_limit), Some(spe_limit)) = limits else { return Err(TaskError::Degenerate("no finite PCA statistic")) };
    let a = args.alarm_rate()?;
    let share = |flags: &[bool]| flags.iter().filter(|&&f| f).count() as f32 / flags.len().max(1) as f32;
    let judge = |rows: ArrayView2<f32>| -> Result<(f32, f32, f32), TaskError> {
        let expectd: Vec<bool> = run_stream(&model, rows, a)?.iter().map(|v| v.flagged).collect();
        let (t2, spe) = pca_stats(rows);
        let t2: Vec<bool> = t2.iter().map(|&v| t2_limit.score(v) > 1.0 - a).collect();
        let spe: Vec<bool> = spe.iter().map(|&v| spe_limit.score(v) > 1.0 - a).collect();
        Ok((share(&expectd), share(&t2), share(&spe)))
    };
    let held_out = judge(normal.slice(s![TEP_FIT_ROWS.., ..]))?;
    let mut faults = Vec::new();
    for k in 1..=21 {
        let path = dir.join(format!("d{k:02}.dat"));
        if !path.is_file() {
            continue;
        }
        let rows = rows_array(&read_table(&path, &TableLayout::default())?)?;
        if rows.ncols() != normal.ncols() {
            let what = format!("the rows of {} (as in d00.dat)", path.display());
            return Err(TaskError::Width { what, expected: normal.ncols(), got: rows.ncols() });
        }
        let (e, t2, spe) = judge(rows.view())?;
        faults.push((k, rows.nrows(), e, t2, spe));
    }
    if args.json {
        let per_fault: Vec<Value> = faults
            .iter()
            .map(|&(k, n, e, t2, spe)| json!({"fault": k, "samples": n, "expectation": e, "pca_t2": t2, "pca_spe": spe}))
            .collect();
        print_json(&json!({
            "task": "wafer",
            "data": "tep",
            "limit": 1.0 - a,
            "pca_components": pca.component_count(),
            "normal_held_out": {"samples": normal.nrows() - TEP_FIT_ROWS, "expectation": held_out.0, "pca_t2": held_out.1, "pca_spe": held_out.2},
            "faults": per_fault,
        }));
    } else {
        println!(
            "TEP: fraction of samples flagged at the {:.0}% limit (PCA: {} components)",
            100.0 * (1.0 - a),
            pca.component_count()
        );
        println!("{:<14} {:>8} {:>12} {:>8} {:>8}", "file", "samples", "expectation", "PCA T2", "PCA SPE");
        println!(
            "{:<14} {:>8} {:>12.3} {:>8.3} {:>8.3}",
            "d00 held out",
            normal.nrows() - TEP_FIT_ROWS,
            held_out.0,
            held_out.1,
            held_out.2
        );
        for (k, n, e, t2, spe) in faults {
            println!("{:<14} {n:>8} {e:>12.3} {t2:>8.3} {spe:>8.3}", format!("d{k:02}"));
        }
    }
    Ok(())
}
