//! Fault detection in drifting processes with emphasised surprises (paper §3.2).
//!
//! A prediction net maps wafer T−1's trace to the expected trace of wafer T, so the slow drift
//! of the chamber is absorbed and what is left, the difference, is evidence of a fault. A
//! detector net reads `[expected, actual, |difference|]` and names the fault type; on generated
//! wafers it reads the expectation moved along the drift direction (below) to the trace, what is
//! left of the difference across it, and how far it moved, so that a maintenance the expectation
//! has not followed yet does not hide a fault's shape. The same model kind serves any stream of
//! fixed-length numeric vectors (`expectd train trace`), with the plain input.
//!
//! Feed policy (see `filter::emphasize`): a trace judged normal feeds the next expectation; one
//! judged faulty feeds it whole along the chamber's drift direction (the first principal
//! component of the good training wafers: wear, and the maintenance that resets it) and only
//! within one residual spread of what was expected across it, so a fault does not become the new
//! normal and a maintenance does not lock the stream into alarms. Models of a user's trace files
//! have no drift direction and feed a faulty row winsorised to within three spreads.
//!
//! Training: the detector learns on its input (as above) where `expected` is the
//! prediction from the last truly normal trace (or the background), with the fault classes
//! repeated to weigh together as much as the normal class, and then a second round on the
//! expectations a stream of the first-round model really held. The baselines train on the same
//! rows, balanced the same way, with the same hidden width and epochs. Every classifier is then
//! set to flag a stated share of good validation rows (`operating_point`).

pub mod baselines;
pub mod eval;
pub mod generator;
pub mod nab;
pub mod nab_score;
pub mod operating_point;
pub mod real;
pub mod train;

use std::path::PathBuf;

use serde_json::json;

use super::SeedRange;
use crate::dataset::{read_table, Table, TableLayout};
use crate::modelfile::{ModelFile, ModelKind};
use crate::report::print_json;
use crate::tasks::TaskError;
use eval::{methods_json, print_table, Rates};
use train::Budget;

/// The share of normal rows a model is set to flag by default.
pub const FALSE_ALARM: f32 = 0.01;
/// The default for a detector trained on a user's labelled file: the most sensitive point that
/// flags none of the normal validation rows (never stricter than argmax). Such a file's
/// validation part holds a hundred-odd normal rows, where 1% is one row and rounding decides
/// what it means; chosen on UCR Wafer's development splits (BENCHMARKS.md).
pub const LABELLED_FALSE_ALARM: f32 = 0.0;
/// Share of a labelled training file held out to set the operating point.
pub const VALIDATION_SHARE: f32 = 0.2;

/// Time-moved copies of each row that a trace file's classifiers also train on
/// ([`train::Jittered`]); chosen on UCR Wafer's development splits (one gave less, three more
/// errors than two).
pub const TRACE_JITTERED_COPIES: usize = 2;

/// Wafers in a generated training run and in its test run. A training run of 15000 holds ~375
/// of each fault type (3000 held ~70, too few for the detector to learn power sags from).
pub const TRAIN_WAFERS: usize = 15000;
pub const TEST_WAFERS: usize = 2000;

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Generated wafers: the mean over these seeds.
    #[command(flatten)]
    pub range: SeedRange,
    #[arg(long, default_value_t = TRAIN_WAFERS)]
    pub wafers: usize,
    #[arg(long, default_value_t = TEST_WAFERS)]
    pub test_wafers: usize,
    /// A labelled trace file (label first, as in the UCR archive) to train on instead.
    #[arg(long)]
    pub train: Option<PathBuf>,
    /// The labelled file to test on; without it, the last `--holdout` share of `--train`.
    #[arg(long, requires = "train")]
    pub test: Option<PathBuf>,
    #[arg(long, default_value_t = 0.3)]
    pub holdout: f32,
    /// Only the first N rows of `--train` (and its `--holdout` share of them as the test): a
    /// development split that leaves the rest of the file held out (UCR Wafer: `--first-rows 700`).
    #[arg(long, requires = "train", conflicts_with = "test")]
    pub first_rows: Option<usize>,
    /// Share of the training rows of a labelled file held out (the last ones) to set the
    /// operating points; generated runs use an independent validation run instead.
    #[arg(long, default_value_t = VALIDATION_SHARE)]
    pub validation: f32,
    /// The label of normal rows in labelled files.
    #[arg(long, default_value = "1", allow_hyphen_values = true)]
    pub normal_label: String,
    /// Tennessee Eastman folder: train unsupervised on d00.dat, report each fault file.
    #[arg(long, conflicts_with = "train")]
    pub tep: Option<PathBuf>,
    /// NAB folder (data/GROUP/*.csv, labels/combined_windows.json, and results/ to compare):
    /// per file, an unlabelled model on its probation, one score per record, NAB's standard
    /// profile beside the published detectors.
    #[arg(long, conflicts_with_all = ["train", "tep"])]
    pub nab: Option<PathBuf>,
    /// NAB: also write expectd's score of every record to this folder, in NAB's results layout
    /// (`expectd/GROUP/expectd_FILE.csv`), for NAB's own scorer.
    #[arg(long, requires = "nab")]
    pub nab_results: Option<PathBuf>,
    /// NAB: windows of W values (default: per file, the length that predicts its probation best).
    #[arg(long)]
    pub window: Option<usize>,
    /// The false-alarm rate a: supervised classifiers are set to flag a share a of the normal
    /// validation rows; unlabelled models flag `fault_score > 1 − a`. Default: 0.01; 0 for the
    /// classifiers of a labelled file (`--train`).
    #[arg(long)]
    pub false_alarm: Option<f32>,
    /// Supervised classifiers flag wherever a fault class wins (argmax), as trained on balanced
    /// classes, instead of at the operating point.
    #[arg(long)]
    pub argmax: bool,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[command(flatten)]
    pub nets: NetArgs,
    /// One JSON object on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Sizes of the nets (every method gets the same).
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct NetArgs {
    /// Linear hidden units of the prediction net (a rank-limited linear map); 0 makes it one
    /// full linear layer. Default: 16 on generated wafers (the served wafer model), 0 on a
    /// user's trace files (Tennessee Eastman's 52 variables lose detection through 16).
    #[arg(long)]
    pub predictor_hidden: Option<usize>,
    /// Hidden tanh units of the detector (and of the no-state baseline).
    #[arg(long, default_value_t = train::DETECTOR_HIDDEN)]
    pub detector_hidden: usize,
    /// Copies of each training row, moved in time by a sample, that the classifiers also train
    /// on. Default: 2 on a user's trace files, 0 on generated wafers.
    #[arg(long)]
    pub jittered_copies: Option<usize>,
    /// Unlabelled models: the weight of the newest frame in the short mean of the difference
    /// statistic that the fault score judges (1: no smoothing).
    #[arg(long, default_value_t = train::SMOOTHING)]
    pub smoothing: f32,
    /// Unlabelled models: how fast a stream's idea of a normal statistic follows it, as the
    /// weight of each frame (0: it keeps the one fitted at training).
    #[arg(long, default_value_t = train::MEMORY)]
    pub memory: f32,
}

impl NetArgs {
    /// The budget for generated wafers.
    pub fn budget(&self, seed: u64) -> Budget {
        self.budget_or(seed, train::PREDICTOR_HIDDEN)
    }

    /// The budget for a user's trace file: no drift direction (the feed stays winsorised), since a
    /// user's rows need not drift along one direction as a worn chamber does, and a prediction
    /// net only where it predicts better than the mean normal row (a user's rows need not be a
    /// time series; otherwise the expectation is their medoid).
    pub fn trace_budget(&self, seed: u64) -> Budget {
        Budget {
            follow_drift: false,
            medoid_if_unpredictable: true,
            jittered_copies: self.jittered_copies.unwrap_or(TRACE_JITTERED_COPIES),
            ..self.budget_or(seed, 0)
        }
    }

    fn budget_or(&self, seed: u64, predictor_hidden: usize) -> Budget {
        Budget {
            predictor_hidden: self.predictor_hidden.unwrap_or(predictor_hidden),
            detector_hidden: self.detector_hidden,
            jittered_copies: self.jittered_copies.unwrap_or(0),
            smoothing: self.smoothing,
            memory: self.memory,
            ..Budget::new(seed)
        }
    }
}

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, default_value_t = TRAIN_WAFERS)]
    pub wafers: usize,
    #[arg(long, default_value = "models/wafer.model")]
    pub out: PathBuf,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LabelColumn {
    First,
}

/// How to read a user's trace file.
#[derive(Debug, Clone, clap::Args)]
pub struct TableArgs {
    /// Rows in stream order; numbers separated by tabs, commas or spaces.
    #[arg(long)]
    pub data: PathBuf,
    /// Where each row's label is (the UCR archive's layout is `first`).
    #[arg(long, value_enum)]
    pub label_column: Option<LabelColumn>,
    /// The file stores one variable per row.
    #[arg(long)]
    pub transpose: bool,
    /// Rows of W consecutive values from a one-column (or `timestamp,value`) stream.
    #[arg(long)]
    pub window: Option<usize>,
}

impl EvalArgs {
    /// The rate supervised classifiers are set to (`None`: argmax): `--false-alarm`, else
    /// `default`, the one for the data at hand.
    pub fn operating_rate(&self, default: f32) -> Result<Option<f32>, TaskError> {
        Ok((!self.argmax).then_some(checked_rate(self.false_alarm.unwrap_or(default))?))
    }

    /// The rate a at which unlabelled models alarm (`fault_score > 1 − a`).
    pub fn alarm_rate(&self) -> Result<f32, TaskError> {
        checked_rate(self.false_alarm.unwrap_or(FALSE_ALARM))
    }
}

fn checked_rate(rate: f32) -> Result<f32, TaskError> {
    if (0.0..1.0).contains(&rate) {
        Ok(rate)
    } else {
        Err(TaskError::argument("--false-alarm", format!("in [0, 1), not {rate}")))
    }
}

impl TableArgs {
    pub fn layout(&self) -> TableLayout {
        TableLayout { label_first: self.label_column.is_some(), transpose: self.transpose, window: self.window }
    }
}

#[derive(Debug, clap::Args)]
pub struct TraceTrainArgs {
    #[command(flatten)]
    pub table: TableArgs,
    /// The label of normal rows.
    #[arg(long, default_value = "1", allow_hyphen_values = true)]
    pub normal_label: String,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value = "trace")]
    pub name: String,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// With labels: the share of normal rows the detector is set to flag, on the last
    /// `--validation` share of the rows (held out from training). Default 0: the most sensitive
    /// point that flags none of them, never stricter than argmax.
    #[arg(long, default_value_t = LABELLED_FALSE_ALARM)]
    pub false_alarm: f32,
    /// With labels: the share of the rows, the last ones, held out from training to set the
    /// detector's operating point (0, or 0.05 to 0.5; default 0.2). 0 holds out nothing and
    /// keeps the argmax rule. Without labels it is refused: the fault score is calibrated on a
    /// held-out part the training chooses itself.
    #[arg(long)]
    pub validation: Option<f32>,
    #[command(flatten)]
    pub nets: NetArgs,
}

/// Rows split at the end: the first for training, the last `share` (at least one row) held out;
/// a share of 0 holds out nothing (the classifiers then keep the argmax rule).
pub fn split_tail(rows: usize, share: f32) -> Result<usize, TaskError> {
    if share == 0.0 {
        return Ok(rows);
    }
    if !(0.05..=0.5).contains(&share) {
        return Err(TaskError::argument("--validation", "0 or in [0.05, 0.5]"));
    }
    Ok(rows - ((rows as f32 * share).round() as usize).clamp(1, rows.saturating_sub(3).max(1)))
}

/// Labels as fault types: `None` for `normal`, else the index of the label among the sorted
/// distinct other labels (returned as the type names).
pub fn fault_labels(labels: &[String], normal: &str) -> (Vec<Option<usize>>, Vec<String>) {
    let mut types: Vec<String> = labels.iter().filter(|l| *l != normal).cloned().collect();
    types.sort();
    types.dedup();
    let indexed = labels.iter().map(|l| types.iter().position(|t| t == l)).collect();
    (indexed, types)
}

pub fn rows_array(table: &Table) -> Result<ndarray::Array2<f32>, TaskError> {
    let width = table.width();
    let flat: Vec<f32> = table.rows.iter().flatten().copied().collect();
    ndarray::Array2::from_shape_vec((table.rows.len(), width), flat)
        .map_err(|_| TaskError::Ragged { what: "the rows of a trace file" })
}

pub fn eval(args: &EvalArgs) -> Result<(), TaskError> {
    if let Some(dir) = &args.tep {
        return real::tep(dir, args);
    }
    if let Some(dir) = &args.nab {
        return nab::nab(dir, args);
    }
    if let Some(train) = &args.train {
        return real::labelled(train, args.test.as_deref(), args);
    }
    if args.wafers < 50 || args.test_wafers < 10 {
        return Err(TaskError::argument("--wafers and --test-wafers", "at least 50 and 10"));
    }
    let mut per_seed = Vec::new();
    let mut all: std::collections::BTreeMap<&'static str, Vec<Rates>> = Default::default();
    let seeds = args.range.list()?;
    let mut confusions = vec![vec![0usize; generator::FAULT_TYPES.len() + 1]; generator::FAULT_TYPES.len()];
    for &seed in &seeds {
        let (methods, confusion) =
            eval::generated(seed, args.wafers, args.test_wafers, args.operating_rate(FALSE_ALARM)?, &args.nets.budget(seed))?;
        if !args.json {
            print_table(&format!("seed {seed}"), &methods);
        }
        let expectation_confusion = eval::confusion_json(&confusion, &eval::fault_type_names());
        per_seed.push(json!({"seed": seed, "methods": methods_json(&methods), "expectation_confusion": expectation_confusion}));
        for (total, row) in confusions.iter_mut().zip(&confusion) {
            for (t, n) in total.iter_mut().zip(row) {
                *t += n;
            }
        }
        for (name, r) in methods {
            all.entry(name).or_default().push(r);
        }
    }
    let mean: std::collections::BTreeMap<&'static str, Rates> = all.iter().map(|(k, v)| (*k, Rates::mean(v))).collect();
    if args.json {
        print_json(&json!({
            "task": "wafer",
            "data": "generated",
            "seeds": seeds,
            "train_wafers": args.wafers,
            "test_wafers": args.test_wafers,
            "fault_types": generator::FAULT_TYPES,
            "methods": methods_json(&mean),
            "expectation_confusion": eval::confusion_json(&confusions, &eval::fault_type_names()),
            "per_seed": per_seed,
        }));
    } else {
        let (first, last) = (args.range.first_seed, args.range.last());
        print_table(&format!("mean over seeds {first}..={last}"), &mean);
        eval::print_confusion(
            "expectation: test faults by how they were judged, all seeds",
            &confusions,
            &eval::fault_type_names(),
        );
    }
    Ok(())
}

pub fn train(args: &TrainArgs) -> Result<(), TaskError> {
    let run = generator::generate(args.wafers, args.seed);
    let budget = Budget::new(args.seed);
    let predictor = train::fit_predictor(run.traces.view(), Some(&run.labels), &budget)?;
    let model = train::supervised_model("wafer", predictor, run.traces.view(), &run.labels, eval::fault_type_names(), &budget)?;
    let validation = eval::validation_run(args.seed);
    let model = operating_point::set_for_stream(model, validation.traces.view(), &validation.labels, FALSE_ALARM)?;
    crate::modelfile::save(&ModelFile { kind: ModelKind::Wafer, model }, &args.out)?;
    eprintln!("wrote {}", args.out.display());
    Ok(())
}

pub fn train_trace(args: &TraceTrainArgs) -> Result<(), TaskError> {
    let table = read_table(&args.table.data, &args.table.layout())?;
    let rows = rows_array(&table)?;
    let budget = args.nets.trace_budget(args.seed);
    let model = match &table.labels {
        Some(labels) => {
            let (labels, types) = fault_labels(labels, &args.normal_label);
            if types.is_empty() {
                return Err(TaskError::NoFaultLabel { normal: args.normal_label.clone() });
            }
            let split = split_tail(rows.nrows(), args.validation.unwrap_or(VALIDATION_SHARE))?;
            let (train_rows, validation) = rows.view().split_at(ndarray::Axis(0), split);
            let predictor = train::fit_predictor(train_rows, Some(&labels[..split]), &budget)?;
            let model = train::supervised_model(&args.name, predictor, train_rows, &labels[..split], types, &budget)?;
            operating_point::set_for_stream(model, validation, &labels[split..], checked_rate(args.false_alarm)?)?
        }
        None if args.validation.is_some() => {
            return Err(TaskError::argument("--validation", "given only with labels (--label-column)"));
        }
        None => train::unsupervised_model(&args.name, rows.view(), &budget)?,
    };
    crate::modelfile::save(&ModelFile { kind: ModelKind::Trace, model }, &args.out)?;
    eprintln!("wrote {} ({} rows of {} values)", args.out.display(), rows.nrows(), rows.ncols());
    Ok(())
}
