//! Hand tracking with an a-priori expectation (paper §3.3, Table 1): the hand will be near
//! where it was. A network trained on simple sequences (only the target hand moves) finds a
//! hand in a 48×48 difference image; on hard sequences (both hands, body and head move) a
//! salient circle around the last estimate is what keeps it on the right one. Alone it does so
//! far from always: when the other hand comes within a circle's width the track can swap to it.
//! Tracking both hands at once, each circle giving up the side of the frame nearer the other
//! hand's track, removes most of those swaps; knowing the other track also brings a lost one
//! back: the whole frame with the other hand's circle moved to the background shows the network
//! only its own hand among the clutter, and two tracks that stay crossed are exchanged
//! (measured in BENCHMARKS.md, `## Hand`).
//!
//! - [`scene`]: the seeded person generator.
//! - [`train`]: the networks and the served models (`expectd train hand`: the right hand;
//!   `--hand both`: both hands at once, the built-in `hands`).
//! - [`track`]: the four methods of Table 1, one hand at a time or both hands at once.
//! - [`eval`]: the distance rule, counts and reports (`expectd eval hand`).
//! - [`user`]: the same on users' labelled frames.
//! - [`video`]: a second, independently written person generator (camera frames) for development.

pub mod eval;
pub mod scene;
pub mod track;
pub mod train;
pub mod user;
pub mod video;

use std::path::PathBuf;

use serde_json::json;

use super::SeedRange;
use crate::filter::Model;
use crate::modelfile::{ModelFile, ModelKind};
use crate::report::{print_json, write_grey_png};
use crate::tasks::TaskError;
use eval::{distance_rule, methods_json, print_counts, EvalSize};
use scene::Hand;
use train::TrainSize;

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Each seed trains both hands' networks and builds its own test sets.
    #[command(flatten)]
    pub range: SeedRange,
    /// One JSON object on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Hard test sequences per seed.
    #[arg(long, default_value_t = EvalSize::FULL.test_sets)]
    pub test_sets: usize,
    /// Frames per test sequence (the paper's test set had 283).
    #[arg(long, default_value_t = EvalSize::FULL.test_frames)]
    pub test_frames: usize,
    /// User data to train on (`frames/` and `labels.csv` with `frame,x,y`); needs `--test`.
    #[arg(long, requires = "test")]
    pub train: Option<PathBuf>,
    /// User data to test on (`labels.csv` may add `other_x,other_y`); needs `--train`.
    #[arg(long, requires = "train")]
    pub test: Option<PathBuf>,
    /// Which hand the user's `x,y` labels follow (`other_x,other_y` the other's); with both
    /// labelled in both folders, both hands are scored and the served pair too.
    #[arg(long, default_value = "right")]
    pub hand: String,
    /// The user's frames are camera images: difference consecutive frames first.
    #[arg(long)]
    pub raw: bool,
    /// Seed for training on user data.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, default_value_t = TrainSize::FULL.max_epochs)]
    pub epochs: usize,
    /// Write example frames (a simple training sequence and a hard test sequence) as PNGs here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, default_value = "models/hand.model")]
    pub out: PathBuf,
    /// Which hand the model follows: left, right, or both at once (the pair, named `hands`: the
    /// right hand's network first, so `x` and `y` are the right hand's and `partner` the left's).
    #[arg(long, default_value = "right")]
    pub hand: String,
    /// Train on a user's labelled frames instead of generated scenes: `frames/` (PNG/JPEG, any
    /// size, resized to 48×48; a sub-folder per sequence) and `labels.csv` with
    /// `frame,x,y[,other_x,other_y]`, positions as fractions of the width and height (`--hand
    /// both` needs the other hand's too).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Which hand `labels.csv`'s `x,y` follow (`other_x,other_y` are the other's).
    #[arg(long, default_value = "right", requires = "data")]
    pub label_hand: String,
    /// The frames are camera images: each is replaced by its difference from the one before, as
    /// the model sees them (the server's frames must then be such differences too).
    #[arg(long, requires = "data")]
    pub raw: bool,
    #[arg(long, default_value_t = TrainSize::FULL.max_epochs)]
    pub epochs: usize,
}

fn parse_hand(name: &str) -> Result<Hand, TaskError> {
    Hand::from_name(name).ok_or_else(|| TaskError::argument("--hand", format!("left or right, not {name:?}")))
}

pub fn eval(args: &EvalArgs) -> Result<(), TaskError> {
    if let (Some(train), Some(test)) = (&args.train, &args.test) {
        let hand = parse_hand(&args.hand)?;
        let report = user::run(train, test, hand, args.raw, args.seed, args.epochs.max(1))?;
        // Both hands when the other one is labelled too (and so the served pair was scored).
        let hands: &[Hand] = if report.pair_runs > 0 { &Hand::BOTH } else { std::slice::from_ref(&hand) };
        if args.json {
            print_json(&json!({
                "task": "hand",
                "train": train.display().to_string(),
                "test": test.display().to_string(),
                "target": hand.name(),
                "test_runs": report.test_runs,
                "pair_runs": report.pair_runs,
                "distance_rule": distance_rule(),
                "methods": methods_json(&report.counts, hands),
            }));
        } else {
            println!(
                "hand tracking on {} (trained on {}), x,y label the {} hand: {}",
                test.display(),
                train.display(),
                hand.name(),
                distance_rule()
            );
            if report.pair_runs == 0 {
                println!("(no other_x,other_y labels in both folders: the other hand and the served pair are not scored)");
            } else {
                println!(
                    "(the other hand and both hands at once on the {} of {} test runs labelled with both hands)",
                    report.pair_runs, report.test_runs
                );
            }
            print_counts(&report.counts, hands);
        }
        return Ok(());
    }
    if args.test_sets == 0 || args.test_frames < 2 {
        return Err(TaskError::argument("--test-sets and --test-frames", "positive and at least 2"));
    }
    let seeds = args.range.list()?;
    let size = EvalSize { train: TrainSize::FULL, test_sets: args.test_sets, test_frames: args.test_frames };
    if let Some(dir) = &args.out {
        write_examples(dir, &seeds, size)?;
    }
    let report = eval::run(&seeds, size)?;
    if args.json {
        print_json(&report.json(size));
    } else {
        report.print_table();
    }
    Ok(())
}

pub fn train(args: &TrainArgs) -> Result<(), TaskError> {
    let which = if args.hand == "both" { None } else { Some(parse_hand(&args.hand)?) };
    let tracks = which.map_or("both hands, the right one first".to_string(), |h| format!("the {} hand", h.name()));
    if let Some(dir) = &args.data {
        let labels = parse_hand(&args.label_hand)?;
        let model = user::train_model(dir, which, labels, args.raw, args.seed, args.epochs.max(1))?;
        crate::modelfile::save(&ModelFile { kind: ModelKind::Hand, model }, &args.out)?;
        eprintln!("wrote {} (tracks {tracks}, trained on {})", args.out.display(), dir.display());
        return Ok(());
    }
    let size = TrainSize { max_epochs: args.epochs.max(1), ..TrainSize::FULL };
    let model = match which {
        None => train::synthetic_pair("hands", size, args.seed)?,
        Some(hand) => {
            let (_, input, role) = train::synthetic_model(hand, size, args.seed)?.into_parts();
            Model::new("hand", input, role)?
        }
    };
    crate::modelfile::save(&ModelFile { kind: ModelKind::Hand, model }, &args.out)?;
    eprintln!("wrote {} (tracks {tracks})", args.out.display());
    Ok(())
}

/// Every fourth of the first 40 frames of seed 1's first training and test sequences.
fn write_examples(dir: &std::path::Path, seeds: &[u64], size: EvalSize) -> Result<(), TaskError> {
    let seed = seeds.first().copied().unwrap_or(1);
    let simple = scene::generate(scene::Motion::Only(Hand::Right), 40, seed);
    let hard = eval::test_sequences(seed, EvalSize { test_sets: 1, ..size });
    for (name, seq) in [("train-right", &simple), ("test", &hard[0])] {
        for t in (0..seq.len().min(40)).step_by(4) {
            write_grey_png(&dir.join(format!("{name}-{t:03}.png")), &seq.frames[t], scene::SIDE, scene::SIDE, 6)?;
        }
    }
    Ok(())
}
