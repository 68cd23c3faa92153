//! Detection rate (faulty rows flagged), false-detection rate (normal rows flagged) and typing
//! accuracy (detected faults given their true type) of each method, on generated runs and on
//! labelled files.

use std::collections::BTreeMap;

use ndarray::ArrayView2;
use serde_json::{json, Value};

use super::baselines::{nearest_neighbour, TraceClassifier};
use super::generator;
use super::operating_point;
use super::train::{fit_predictor, identity, supervised_model, Budget};
use crate::filter::{step, Model, RoleState, TaskOutput};
use crate::tasks::TaskError;

#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Rates {
    pub detection: f32,
    pub false_detection: f32,
    /// `None` when no fault was detected.
    pub typing: Option<f32>,
    pub faulty: usize,
    pub normal: usize,
}

impl Rates {
    /// `truth` and `judged`: per row, the fault type (`None` = normal).
    pub fn of(truth: &[Option<usize>], judged: &[Option<usize>]) -> Self {
        let (mut faulty, mut normal, mut detected, mut false_alarms, mut typed) = (0, 0, 0, 0, 0);
        for (t, j) in truth.iter().zip(judged) {
            match (t, j) {
                (Some(t), Some(j)) => {
                    faulty += 1;
                    detected += 1;
                    typed += usize::from(t == j);
                }
                (Some(_), None) => faulty += 1,
                (None, Some(_)) => {
                    normal += 1;
                    false_alarms += 1;
                }
                (None, None) => normal += 1,
            }
        }
        let share = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f32 / b as f32 };
        Rates {
            detection: share(detected, faulty),
            false_detection: share(false_alarms, normal),
            typing: (detected > 0).then(|| share(typed, detected)),
            faulty,
            normal,
        }
    }

    /// Mean of several runs' rates (typing over the runs that detected something).
    pub fn mean(all: &[Rates]) -> Rates {
        let n = all.len().max(1) as f32;
        let typed: Vec<f32> = all.iter().filter_map(|r| r.typing).collect();
        Rates {
            detection: all.iter().map(|r| r.detection).sum::<f32>() / n,
            false_detection: all.iter().map(|r| r.false_detection).sum::<f32>() / n,
            typing: (!typed.is_empty()).then(|| typed.iter().sum::<f32>() / typed.len() as f32),
            faulty: all.iter().map(|r| r.faulty).sum(),
            normal: all.iter().map(|r| r.normal).sum(),
        }
    }

    pub fn to_json(self) -> Value {
        json!({"detection": self.detection, "false_detection": self.false_detection, "typing": self.typing,
               "faulty_rows": self.faulty, "normal_rows": self.normal})
    }
}

/// One row's verdict as a stream gives it.
#[derive(Clone, Debug, PartialEq)]
pub struct Verdict {
    pub fault_score: f32,
    /// The raw statistic an unlabelled model's score judges (`None` for a detector).
    pub statistic: Option<f32>,
    /// From the detector; `None` for normal or for a model without detector.
    pub fault_type: Option<usize>,
    pub flagged: bool,
}

/// Runs `rows` in order through `model` as one stream, exactly as the server does. A model with
/// a detector flags what its detector calls a fault; one without flags `fault_score > 1 − a`.
pub fn run_stream(model: &Model, rows: ArrayView2<f32>, false_alarm_rate: f32) -> Result<Vec<Verdict>, TaskError> {
    let mut state = RoleState::new(model);
    let mut verdicts = Vec::with_capacity(rows.nrows());
    for row in rows.outer_iter() {
        let frame = row.to_vec();
        let s = step(model, &state, &frame)?;
        let verdict = match s.result.output {
            TaskOutput::Fault { fault_type, .. } => Verdict {
                fault_score: s.result.fault_score,
                statistic: s.result.statistic,
                fault_type,
                flagged: fault_type.is_some(),
            },
            _ => Verdict {
                fault_score: s.result.fault_score,
                statistic: s.result.statistic,
                fault_type: None,
                flagged: s.result.fault_score > 1.0 - false_alarm_rate,
            },
        };
        verdicts.push(verdict);
        state = s.state;
    }
    Ok(verdicts)
}

/// Flagged rows as judged fault types (a flag without a type counts as type 0).
pub fn judged(verdicts: &[Verdict]) -> Vec<Option<usize>> {
    verdicts.iter().map(|v| v.flagged.then(|| v.fault_type.unwrap_or(0))).collect()
}

/// Each method's rates, by name.
pub type Methods = BTreeMap<&'static str, Rates>;

/// Labelled rows in stream order: traces and, per row, the fault type (`None` = normal).
pub type Labelled<'a> = (ArrayView2<'a, f32>, &'a [Option<usize>]);

/// Where the classifiers operate: each flags a share `false_alarm` of the normal rows of
/// `validation` (see `operating_point`), or, with `None`, wherever a fault class wins (argmax).
#[derive(Clone, Copy, Debug)]
pub struct Operating<'a> {
    pub validation: Labelled<'a>,
    pub false_alarm: Option<f32>,
}

/// Every method trained on `train`, put at its operating point and judged on `test`, with the
/// expectation method's judgement of each test row. `with_neighbour` adds 1-NN Euclidean, the
/// usual reference on labelled archives.
pub fn compare(
    name: &str,
    train: Labelled,
    operating: Operating,
    test: Labelled,
    fault_types: &[String],
    budget: &Budget,
    with_neighbour: bool,
) -> Result<(Methods, Vec<Option<usize>>), TaskError> {
    let (rows, labels) = train;
    let (validation, validation_labels) = operating.validation;
    let at_operating_point = |model: Model| -> Result<Model, TaskError> {
        match operating.false_alarm {
            Some(rate) => operating_point::set_for_stream(model, validation, validation_labels, rate),
            None => Ok(model),
        }
    };
    let classifier = |hidden| -> Result<TraceClassifier, TaskError> {
        let mut c = TraceClassifier::fit(rows, labels, fault_types.len(), hidden, budget)?;
        if let Some(rate) = operating.false_alarm {
            c.set_operating_point(validation, validation_labels, rate)?;
        }
        Ok(c)
    };
    let predictor = fit_predictor(rows, Some(labels), budget)?;
    let expectation = at_operating_point(supervised_model(name, predictor, rows, labels, fault_types.to_vec(), budget)?)?;
    let (test_rows, truth) = test;
    let mut methods = BTreeMap::new();
    let expectation_judged = judged(&run_stream(&expectation, test_rows, 0.0)?);
    methods.insert("expectation", Rates::of(truth, &expectation_judged));
    let last_good =
        at_operating_point(supervised_model("last_good", identity(rows.ncols())?, rows, labels, fault_types.to_vec(), budget)?)?;
    let perceptron = classifier(None)?;
    let no_state = classifier(Some(budget.detector_hidden))?;

    methods.insert("last_good", Rates::of(truth, &judged(&run_stream(&last_good, test_rows, 0.0)?)));
    methods.insert("perceptron", Rates::of(truth, &perceptron.judge(test_rows)));
    methods.insert("no_state", Rates::of(truth, &no_state.judge(test_rows)));
    if with_neighbour {
        // 1-NN has nothing to set, so it gets the validation rows as references too.
        let references = ndarray::concatenate![ndarray::Axis(0), rows, validation];
        let reference_labels: Vec<Option<usize>> = labels.iter().chain(validation_labels).copied().collect();
        methods
            .insert("nearest_neighbour", Rates::of(truth, &nearest_neighbour(references.view(), &reference_labels, test_rows)));
    }
    Ok((methods, expectation_judged))
}

pub fn fault_type_names() -> Vec<String> {
    generator::FAULT_TYPES.iter().map(|s| s.to_string()).collect()
}

/// Wafers of the independent validation run on whose good wafers the operating points are set.
/// Runs differ in their maintenances, and a wafer after one is where false alarms cluster, so
/// the run is long enough to hold a dozen (1000 wafers held four or five: on development seeds
/// the 1% set there came out as up to 3.2% on a test run).
pub const VALIDATION_WAFERS: usize = 3000;

/// The validation run of a seed (its good wafers set the operating points).
pub fn validation_run(seed: u64) -> generator::WaferRun {
    generator::generate(VALIDATION_WAFERS, seed.wrapping_add(0xa11d_0000))
}

/// One seed on generated wafers: train on one run, set the operating points on a second and
/// test on a third, all independent. `false_alarm`: see [`Operating`]. Also returns the
/// expectation method's [`confusion`] on the test run.
pub fn generated(
    seed: u64,
    train_wafers: usize,
    test_wafers: usize,
    false_alarm: Option<f32>,
    budget: &Budget,
) -> Result<(Methods, Vec<Vec<usize>>), TaskError> {
    let train = generator::generate(train_wafers, seed);
    let validation = validation_run(seed);
    let test = generator::generate(test_wafers, seed.wrapping_add(0x5eed_0000));
    let budget = Budget { seed, ..*budget };
    let (methods, expectation_judged) = compare(
        "wafer",
        (train.traces.view(), &train.labels),
        Operating { validation: (validation.traces.view(), &validation.labels), false_alarm },
        (test.traces.view(), &test.labels),
        &fault_type_names(),
        &budget,
        false,
    )?;
    Ok((methods, confusion(&test.labels, &expectation_judged, generator::FAULT_TYPES.len())))
}

/// Per true fault type, how its rows were judged: column 0 missed (judged normal), column k + 1
/// judged type k.
pub fn confusion(truth: &[Option<usize>], judged: &[Option<usize>], types: usize) -> Vec<Vec<usize>> {
    let mut counts = vec![vec![0; types + 1]; types];
    for (t, j) in truth.iter().zip(judged) {
        if let Some(row) = t.and_then(|t| counts.get_mut(t)) {
            if let Some(cell) = row.get_mut(j.map_or(0, |j| j + 1)) {
                *cell += 1;
            }
        }
    }
    counts
}

/// [`confusion`] as `{true type: {"missed": n, judged type: n, ..}}`.
pub fn confusion_json(counts: &[Vec<usize>], names: &[String]) -> Value {
    let column = |k: usize| if k == 0 { "missed".to_string() } else { names.get(k - 1).cloned().unwrap_or_default() };
    Value::Object(
        counts
            .iter()
            .zip(names)
            .map(|(row, name)| {
                (name.clone(), Value::Object(row.iter().enumerate().map(|(k, &n)| (column(k), json!(n))).collect()))
            })
            .collect(),
    )
}

pub fn print_confusion(title: &str, counts: &[Vec<usize>], names: &[String]) {
    println!("{title}");
    print!("{:<14} {:>7}", "true type", "missed");
    names.iter().for_each(|n| print!(" {n:>13}"));
    println!();
    for (row, name) in counts.iter().zip(names) {
        print!("{name:<14}");
        row.iter().enumerate().for_each(|(k, n)| if k == 0 { print!(" {n:>7}") } else { print!(" {n:>13}") });
        println!();
    }
}

/// The JSON the issue specifies: `{"task":"wafer","methods":{name:{detection,..}}}` plus extras.
pub fn methods_json(methods: &BTreeMap<&'static str, Rates>) -> Value {
    Value::Object(methods.iter().map(|(k, r)| (k.to_string(), r.to_json())).collect())
}

pub fn print_table(title: &str, methods: &BTreeMap<&'static str, Rates>) {
    println!("{title}");
    println!("{:<18} {:>10} {:>16} {:>8}", "method", "detection", "false detection", "typing");
    for name in ["expectation", "perceptron", "no_state", "last_good", "nearest_neighbour"] {
        if let Some(r) = methods.get(name) {
            let typing = r.typing.map_or("-".to_string(), |t| format!("{:.1}%", 100.0 * t));
            println!("{name:<18} {:>9.1}% {:>15.1}% {typing:>8}", 100.0 * r.detection, 100.0 * r.false_detection);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn confusion_counts_misses_and_types() {
        let truth = [None, Some(0), Some(0), Some(1), Some(1)];
        let judged = [Some(1), None, Some(0), Some(0), Some(1)];
        assert_eq!(confusion(&truth, &judged, 2), vec![vec![1, 1, 0], vec![0, 1, 1]]);
    }

    #[test]
    fn rates_count_each_kind_of_row() {
        let truth = [None, None, Some(0), Some(1), Some(1), None];
        let judged = [None, Some(2), Some(0), Some(0), None, None];
        let r = Rates::of(&truth, &judged);
        assert_eq!((r.faulty, r.normal), (3, 3));
        assert!((r.detection - 2.0 / 3.0).abs() < 1e-6);
        assert!((r.false_detection - 1.0 / 3.0).abs() < 1e-6);
        assert_eq!(r.typing, Some(0.5));
    }
}
