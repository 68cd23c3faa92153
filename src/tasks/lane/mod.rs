//! Lane-marker tracking with de-emphasised surprises (paper §3.1).
//!
//! A tracker reads the lane marking's column in row 20 of a 30×32 road image; the expectation
//! of the next frame, drawn from its hidden units, marks what is surprising, and surprising
//! pixels are pulled to the road's grey before the tracker sees them. `road` generates seeded
//! sequences with switchable distractors, `train` is the recipe with filtering feedback, `eval`
//! compares it with the same recipe unfiltered.

pub mod data;
pub mod eval;
pub mod model;
pub mod road;
pub mod train;

use std::path::PathBuf;

use serde_json::json;

use super::SeedRange;
use crate::filter::Surprise;
use crate::modelfile::{ModelFile, ModelKind};
use crate::report::print_json;
use crate::tasks::TaskError;
use eval::{generated_training, run_seed, run_user, Comparison, Size};

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub range: SeedRange,
    /// User data to train on (`frames/` and `labels.csv` with `frame,x`); needs `--test`.
    #[arg(long, requires = "test")]
    pub train: Option<PathBuf>,
    /// User data to test on.
    #[arg(long, requires = "train")]
    pub test: Option<PathBuf>,
    /// Model seed for user data.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// One JSON object on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
    #[arg(long, value_enum, default_value_t = SurpriseRule::TwoFrames)]
    pub surprise: SurpriseRule,
}

/// How the de-emphasis filter measures a pixel's surprise.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SurpriseRule {
    /// Against the last two frames' expectations, darker-than-expected counting double (the recipe).
    TwoFrames,
    /// `|x − expected|` against the last frame's expectation only (the paper's rule).
    OneFrame,
}

impl SurpriseRule {
    /// The attention recipe with this rule.
    pub fn recipe(self) -> train::Recipe {
        let surprise = match self {
            SurpriseRule::TwoFrames => train::SURPRISE,
            SurpriseRule::OneFrame => Surprise::Last,
        };
        train::Recipe { surprise, ..train::Recipe::attention() }
    }
}

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// User data (`frames/` and `labels.csv` with `frame,x`) instead of generated sequences.
    #[arg(long)]
    pub data: Option<PathBuf>,
    #[arg(long, default_value = "models/lane.model")]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value_t = SurpriseRule::TwoFrames)]
    pub surprise: SurpriseRule,
    /// How strongly unexpected pixels are pulled toward the background: each moves
    /// min(1, gain × its surprise) of the way. 0 makes the baseline `eval lane` compares with
    /// (the same training, every frame passed unchanged).
    #[arg(long, default_value_t = train::GAIN, allow_hyphen_values = true)]
    pub gain: f32,
}

fn comparison_json(c: &Comparison) -> serde_json::Value {
    json!({"baseline_mae": c.baseline, "attention_mae": c.attention, "improvement": c.improvement()})
}

fn scene_json(scene: &road::Scene) -> serde_json::Value {
    scene.describe().into_iter().map(|(name, s)| (name.to_string(), json!(s))).collect::<serde_json::Map<_, _>>().into()
}

pub fn eval(args: &EvalArgs) -> Result<(), TaskError> {
    if let (Some(train_dir), Some(test_dir)) = (&args.train, &args.test) {
        return eval_user(train_dir, test_dir, args);
    }
    let seeds = args.range.list()?;
    let recipe = args.surprise.recipe();
    let reports = seeds.iter().map(|&s| run_seed(s, Size::FULL, &recipe)).collect::<Result<Vec<_>, _>>()?;
    let all = Comparison::mean(reports.iter().map(|r| r.all));
    let per_type: Vec<(String, Comparison)> = reports[0]
        .per_distractor
        .iter()
        .enumerate()
        .map(|(i, (d, _))| {
            (
                d.map_or("clean", road::Distractor::name).to_string(),
                Comparison::mean(reports.iter().map(|r| r.per_distractor[i].1)),
            )
        })
        .collect();
    let wins = reports.iter().filter(|r| r.all.attention < r.all.baseline).count();
    let seconds: Vec<f64> = reports.iter().map(|r| r.attention_seconds).collect();
    if args.json {
        print_json(&json!({
            "task": "lane",
            "data": "generated",
            "baseline_mae": all.baseline,
            "attention_mae": all.attention,
            "improvement": all.improvement(),
            "attention_better_on_seeds": wins,
            "per_seed": reports.iter().map(|r| json!({
                "seed": r.seed,
                "baseline_mae": r.all.baseline,
                "attention_mae": r.all.attention,
                "improvement": r.all.improvement(),
                "baseline_validation_mae_by_round": r.baseline_rounds,
                "attention_validation_mae_by_round": r.attention_rounds,
                "attention_train_seconds": r.attention_seconds,
            })).collect::<Vec<_>>(),
            "per_distractor": per_type.iter().map(|(n, c)| (n.clone(), comparison_json(c))).collect::<serde_json::Map<_, _>>(),
            "train_distractors": scene_json(&road::Scene::training()),
            "test_distractors": scene_json(&road::Scene::test()),
            "hidden_units": train::HIDDEN,
            "gain": train::GAIN,
            "surprise": format!("{:?}", recipe.surprise),
            "frames": {"train": Size::FULL.train_sequences * Size::FULL.frames, "validation": Size::FULL.valid_sequences * Size::FULL.frames, "test_per_scene": Size::FULL.test_sequences * Size::FULL.frames},
        }));
    } else {
        let (first, last) = (args.range.first_seed, args.range.last());
        println!("lane, seeds {first}..={last}: mean absolute error of the marking column in row 20 (pixels of 32)");
        println!("{:<16} {:>10} {:>10} {:>12}", "test scene", "baseline", "attention", "improvement");
        let line = |name: &str, c: &Comparison| {
            println!("{name:<16} {:>10.3} {:>10.3} {:>12.3}", c.baseline, c.attention, c.improvement())
        };
        line("all distractors", &all);
        for (name, c) in &per_type {
            line(name, c);
        }
        println!("\nper seed (all distractors):");
        for r in &reports {
            println!(
                "  seed {}: baseline {:.3}, attention {:.3}, improvement {:.3}; attention trained in {:.1} s, validation MAE by round {:?}",
                r.seed,
                r.all.baseline,
                r.all.attention,
                r.all.improvement(),
                r.attention_seconds,
                r.attention_rounds
            );
        }
        println!("attention better on {wins} of {} seeds; mean training time {:.1} s", reports.len(), mean(&seconds));
    }
    Ok(())
}

fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len().max(1) as f64
}

fn eval_user(train_dir: &std::path::Path, test_dir: &std::path::Path, args: &EvalArgs) -> Result<(), TaskError> {
    let (c, labelled) = run_user(train_dir, test_dir, args.seed, &args.surprise.recipe())?;
    if args.json {
        print_json(&json!({
            "task": "lane",
            "data": {"train": train_dir.display().to_string(), "test": test_dir.display().to_string()},
            "baseline_mae": c.baseline,
            "attention_mae": c.attention,
            "improvement": c.improvement(),
            "per_seed": [{"seed": args.seed, "baseline_mae": c.baseline, "attention_mae": c.attention}],
            "test_frames_labelled": labelled,
        }));
    } else {
        println!(
            "lane on {} → {}: baseline MAE {:.3} px, attention MAE {:.3} px, improvement {:.3}",
            train_dir.display(),
            test_dir.display(),
            c.baseline,
            c.attention,
            c.improvement()
        );
    }
    Ok(())
}

pub fn train(args: &TrainArgs) -> Result<(), TaskError> {
    if !(args.gain.is_finite() && args.gain >= 0.0) {
        return Err(TaskError::argument("--gain", "finite and at least 0"));
    }
    let (train_set, valid) = match &args.data {
        Some(dir) => data::split_for_validation(data::load(dir)?),
        None => generated_training(args.seed, Size::FULL),
    };
    let recipe = train::Recipe { gain: args.gain, ..args.surprise.recipe() };
    let trained = train::train(&train_set, &valid, &recipe, args.seed)?;
    crate::modelfile::save(&ModelFile { kind: ModelKind::Lane, model: trained.model }, &args.out)?;
    eprintln!("wrote {} (validation MAE by round {:?})", args.out.display(), trained.validation_mae);
    Ok(())
}
