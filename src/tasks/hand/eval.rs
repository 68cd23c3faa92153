//! Table 1: per method and target hand, how often the estimate was on the left hand, the right
//! hand, or neither.
//!
//! Distance rule: an estimate is *on* a hand when it lies within [`ON_HAND`] pixels (twice the
//! hand's radius) of that hand's centre; when both hands are that close, the nearer one counts.
//! Correct means on the target hand.

use std::collections::BTreeMap;

use serde_json::{json, Value};

use super::scene::{self, Hand, Motion, Sequence, HAND_RADIUS};
use super::track::{pair_model, track, track_both, Estimate, Method};
use super::train::{synthetic_model, TrainSize};
use crate::filter::{Model, Role, Saliency, Target};
use crate::tasks::TaskError;

pub const ON_HAND: f32 = 2.0 * HAND_RADIUS;
/// Hands closer than this (centre to centre) share a salient circle.
const CLOSE: f32 = 9.0;
/// A hand closer than this to the face's centre is "at the face".
const NEAR_FACE: f32 = 9.0;
const FACE: (f32, f32) = (24.0, 11.0);

/// Where an estimate landed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Found {
    Target,
    Other,
    Neither,
}

fn distance(a: (f32, f32), b: (f32, f32)) -> f32 {
    (a.0 - b.0).hypot(a.1 - b.1)
}

/// The distance rule; `other` is `None` when the other hand's position is unknown.
pub fn classify(estimate: (f32, f32), target: (f32, f32), other: Option<(f32, f32)>) -> Found {
    let dt = distance(estimate, target);
    let d_other = other.map_or(f32::INFINITY, |o| distance(estimate, o));
    if dt <= ON_HAND && dt <= d_other {
        Found::Target
    } else if d_other <= ON_HAND {
        Found::Other
    } else {
        Found::Neither
    }
}

/// Frames on each hand and on neither, for one target hand.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counts {
    pub left: usize,
    pub right: usize,
    pub neither: usize,
}

impl Counts {
    pub fn frames(&self) -> usize {
        self.left + self.right + self.neither
    }

    pub fn on(&self, hand: Hand) -> usize {
        match hand {
            Hand::Left => self.left,
            Hand::Right => self.right,
        }
    }

    /// Percent of frames on `hand`.
    pub fn percent(&self, hand: Hand) -> f32 {
        100.0 * self.on(hand) as f32 / self.frames().max(1) as f32
    }

    fn add(&mut self, target: Hand, found: Found) {
        match (found, target) {
            (Found::Target, Hand::Left) | (Found::Other, Hand::Right) => self.left += 1,
            (Found::Target, Hand::Right) | (Found::Other, Hand::Left) => self.right += 1,
            (Found::Neither, _) => self.neither += 1,
        }
    }

    pub fn merge(&mut self, other: &Counts) {
        self.left += other.left;
        self.right += other.right;
        self.neither += other.neither;
    }

    fn json(&self, target: Hand) -> Value {
        json!({"correct": round(self.percent(target)), "L": self.left, "R": self.right, "none": self.neither, "frames": self.frames()})
    }
}

/// How the salient circle's widening behaved: frames seen through a widened circle, losses (on
/// the target, then off it) and how many of those came back on it, with the frames it took.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Reacquisition {
    pub frames: usize,
    pub widened_frames: usize,
    pub losses: usize,
    pub recoveries: usize,
    pub recovery_frames: usize,
}

impl Reacquisition {
    fn merge(&mut self, o: &Reacquisition) {
        self.frames += o.frames;
        self.widened_frames += o.widened_frames;
        self.losses += o.losses;
        self.recoveries += o.recoveries;
        self.recovery_frames += o.recovery_frames;
    }

    fn measure(estimates: &[Estimate], found: &[Found], base_radius: f32) -> Self {
        let mut r = Reacquisition {
            frames: estimates.len(),
            widened_frames: estimates.iter().filter(|e| e.radius.is_some_and(|x| x > base_radius)).count(),
            ..Default::default()
        };
        let mut lost_at = None;
        for (t, pair) in found.windows(2).enumerate() {
            match (pair[0] == Found::Target, pair[1] == Found::Target) {
                (true, false) => {
                    r.losses += 1;
                    lost_at = Some(t + 1);
                }
                (false, true) => {
                    if let Some(start) = lost_at.take() {
                        r.recoveries += 1;
                        r.recovery_frames += t + 1 - start;
                    }
                }
                _ => {}
            }
        }
        r
    }

    fn json(&self) -> Value {
        json!({
            "frames": self.frames,
            "widened_frames": self.widened_frames,
            "losses": self.losses,
            "recoveries": self.recoveries,
            "mean_frames_to_recover": if self.recoveries > 0 { json!(round(self.recovery_frames as f32 / self.recoveries as f32)) } else { Value::Null },
        })
    }
}

/// Labelled frames to score one hand on: target positions and, where known, the other hand's.
pub struct Scored<'a> {
    pub frames: &'a [Vec<f32>],
    pub target: Vec<(f32, f32)>,
    pub other: Vec<Option<(f32, f32)>>,
}

impl<'a> Scored<'a> {
    pub fn synthetic(seq: &'a Sequence, hand: Hand) -> Self {
        let other = match hand {
            Hand::Left => Hand::Right,
            Hand::Right => Hand::Left,
        };
        Scored { frames: &seq.frames, target: seq.hand(hand).to_vec(), other: seq.hand(other).iter().map(|&p| Some(p)).collect() }
    }
}

/// Runs `method` over `data` for target `hand`: counts and the re-acquisition record.
pub fn score(model: &Model, method: Method, data: &Scored, hand: Hand) -> Result<(Counts, Reacquisition), TaskError> {
    let Some(&start) = data.target.first() else { return Ok(Default::default()) };
    let estimates = track(model, method, data.frames, start)?;
    Ok(judge(model, &estimates, data, hand))
}

/// Counts and the re-acquisition record of `estimates` of `data`'s target `hand`.
pub fn judge(model: &Model, estimates: &[Estimate], data: &Scored, hand: Hand) -> (Counts, Reacquisition) {
    let found: Vec<Found> =
        estimates.iter().zip(&data.target).zip(&data.other).map(|((e, &t), &o)| classify((e.x, e.y), t, o)).collect();
    let mut counts = Counts::default();
    found.iter().for_each(|&f| counts.add(hand, f));
    let base = match model.role() {
        Role::Saliency(t) => t.saliency().radius,
        _ => f32::INFINITY,
    };
    (counts, Reacquisition::measure(estimates, &found, base))
}

/// How hard the test sequences are.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SceneStats {
    pub frames: usize,
    pub crossed: usize,
    pub close: usize,
    pub at_face: usize,
}

impl SceneStats {
    fn add(&mut self, seq: &Sequence) {
        for (&l, &r) in seq.left.iter().zip(&seq.right) {
            self.frames += 1;
            self.crossed += usize::from(l.0 > r.0);
            self.close += usize::from(distance(l, r) < CLOSE);
            self.at_face += usize::from(distance(l, FACE) < NEAR_FACE || distance(r, FACE) < NEAR_FACE);
        }
    }
}

/// What one evaluation measured.
#[derive(Clone, Debug, Default)]
pub struct HandReport {
    pub seeds: Vec<u64>,
    /// (method, hand) → counts over all seeds and test sets.
    pub counts: BTreeMap<(&'static str, &'static str), Counts>,
    /// Per seed, (method, hand) → percent correct.
    pub per_seed: Vec<BTreeMap<(&'static str, &'static str), f32>>,
    /// Per hand: the expectation method, and the same without widening (growth 0).
    pub reacquisition: BTreeMap<&'static str, (Reacquisition, Counts, Reacquisition)>,
    pub scene: SceneStats,
    /// The lost-peak thresholds the calibration chose, per seed and hand.
    pub lost_peaks: Vec<(u64, &'static str, f32)>,
}

#[derive(Clone, Copy, Debug)]
pub struct EvalSize {
    pub train: TrainSize,
    pub test_sets: usize,
    pub test_frames: usize,
}

impl EvalSize {
    pub const FULL: EvalSize = EvalSize { train: TrainSize::FULL, test_sets: 3, test_frames: 300 };
}

pub fn test_sequences(seed: u64, size: EvalSize) -> Vec<Sequence> {
    (0..size.test_sets)
        .map(|k| scene::generate(Motion::Everything, size.test_frames, 0x7e57_0000 + seed * 100 + k as u64))
        .collect()
}

/// A row of Table 1: a method, run one hand at a time, or the expectation tracking both hands at
/// once through the served pair model ([`track_both`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Row {
    pub method: Method,
    pub joint: bool,
}

impl Row {
    /// The four methods, one hand at a time, then the expectation tracking both hands at
    /// once (the served step).
    pub const TABLE: [Row; 5] = [
        Row { method: Method::None, joint: false },
        Row { method: Method::Heuristics, joint: false },
        Row { method: Method::Expectation, joint: false },
        Row { method: Method::ExpectationHeuristics, joint: false },
        Row { method: Method::Expectation, joint: true },
    ];

    pub fn name(self) -> &'static str {
        match (self.method, self.joint) {
            (Method::Expectation, true) => "expectation_both_hands",
            (method, _) => method.name(),
        }
    }

    /// Both hands' estimates over `seq`: `models` the left and right hands', `pair` the two
    /// joined ([`pair_model`]).
    fn track(self, models: [&Model; 2], pair: &Model, seq: &Sequence) -> Result<[Vec<Estimate>; 2], TaskError> {
        let starts = [seq.left.first().copied().unwrap_or_default(), seq.right.first().copied().unwrap_or_default()];
        if self.joint {
            return Ok(track_both(pair, &seq.frames, starts)?);
        }
        Ok([track(models[0], self.method, &seq.frames, starts[0])?, track(models[1], self.method, &seq.frames, starts[1])?])
    }
}

/// Trains both hands' networks on each seed and scores every row on hard test sequences.
pub fn run(seeds: &[u64], size: EvalSize) -> Result<HandReport, TaskError> {
    let mut report = HandReport { seeds: seeds.to_vec(), ..Default::default() };
    for &seed in seeds {
        let tests = test_sequences(seed, size);
        tests.iter().for_each(|s| report.scene.add(s));
        let models = [synthetic_model(Hand::Left, size.train, seed)?, synthetic_model(Hand::Right, size.train, seed)?];
        for (hand, model) in Hand::BOTH.into_iter().zip(&models) {
            if let Role::Saliency(t) = model.role() {
                report.lost_peaks.push((seed, hand.name(), t.saliency().lost_peak));
            }
        }
        let pair = pair_model("hands", &models[1], &models[0])?;
        let fixed = [without_widening(&models[0])?, without_widening(&models[1])?];
        let mut seed_counts: BTreeMap<(&'static str, &'static str), Counts> = BTreeMap::new();
        for seq in &tests {
            for row in Row::TABLE {
                let estimates = row.track([&models[0], &models[1]], &pair, seq)?;
                // Re-acquisition is measured on the served expectation row, against the same
                // without widening.
                let main = row == Row { method: Method::Expectation, joint: false };
                let fixed_estimates = if main { Some(row.track([&fixed[0], &fixed[1]], &pair, seq)?) } else { None };
                for (k, hand) in Hand::BOTH.into_iter().enumerate() {
                    let data = Scored::synthetic(seq, hand);
                    let (counts, reacq) = judge(&models[k], &estimates[k], &data, hand);
                    seed_counts.entry((row.name(), hand.name())).or_default().merge(&counts);
                    if let Some(f) = &fixed_estimates {
                        let (fixed_counts, fixed_reacq) = judge(&fixed[k], &f[k], &data, hand);
                        let entry = report.reacquisition.entry(hand.name()).or_default();
                        entry.0.merge(&reacq);
                        entry.1.merge(&fixed_counts);
                        entry.2.merge(&fixed_reacq);
                    }
                }
            }
        }
        let mut seed_percent = BTreeMap::new();
        for ((row, hand), counts) in seed_counts {
            let target = Hand::from_name(hand).unwrap_or(Hand::Right);
            seed_percent.insert((row, hand), counts.percent(target));
            report.counts.entry((row, hand)).or_default().merge(&counts);
        }
        report.per_seed.push(seed_percent);
    }
    Ok(report)
}

/// The same model with the circle never widening: what re-acquisition is measured against.
fn without_widening(model: &Model) -> Result<Model, TaskError> {
    let Role::Saliency(t) = model.role() else { return Ok(model.clone()) };
    let fixed = Target::new(t.task().clone(), Saliency { growth: 0.0, ..*t.saliency() }, t.calibration().cloned())?;
    Ok(Model::new(model.name(), model.input().clone(), Role::Saliency(fixed))?)
}

/// Two decimals: one frame of 4 500 is 0.022 points, so one decimal could round a figure up onto
/// the 95% target (94.96 to 95.0).
fn round(v: f32) -> f32 {
    (v * 100.0).round() / 100.0
}

pub fn methods_json(counts: &BTreeMap<(&'static str, &'static str), Counts>, hands: &[Hand]) -> Value {
    let mut methods = serde_json::Map::new();
    for name in Row::TABLE.map(Row::name) {
        let per_hand: serde_json::Map<String, Value> = hands
            .iter()
            .filter_map(|&hand| counts.get(&(name, hand.name())).map(|c| (hand.name().to_string(), c.json(hand))))
            .collect();
        if !per_hand.is_empty() {
            methods.insert(name.into(), Value::Object(per_hand));
        }
    }
    Value::Object(methods)
}

pub fn distance_rule() -> String {
    format!("estimate on a hand when within {ON_HAND} px of its centre (nearer hand when both are); correct = on the target hand")
}

impl HandReport {
    pub fn json(&self, size: EvalSize) -> Value {
        let reacq: serde_json::Map<String, Value> = self
            .reacquisition
            .iter()
            .map(|(hand, (with, fixed_counts, fixed))| {
                let target = Hand::from_name(hand).unwrap_or(Hand::Right);
                (
                    hand.to_string(),
                    json!({"widening": with.json(), "fixed_radius": {"correct": round(fixed_counts.percent(target)), "record": fixed.json()}}),
                )
            })
            .collect();
        json!({
            "task": "hand",
            "seeds": self.seeds,
            "test_sets_per_seed": size.test_sets,
            "test_frames_per_set": size.test_frames,
            "distance_rule": distance_rule(),
            "methods": methods_json(&self.counts, &Hand::BOTH),
            "per_seed": self.per_seed.iter().zip(&self.seeds).map(|(m, seed)| {
                let mut o = serde_json::Map::new();
                o.insert("seed".into(), json!(seed));
                for ((method, hand), p) in m {
                    o.insert(format!("{method}/{hand}"), json!(round(*p)));
                }
                Value::Object(o)
            }).collect::<Vec<_>>(),
            "reacquisition": reacq,
            "lost_peak": self.lost_peaks.iter().map(|(s, h, e)| json!({"seed": s, "hand": h, "lost_peak": e})).collect::<Vec<_>>(),
            "scene": {
                "frames": self.scene.frames,
                "hands_crossed": self.scene.crossed,
                "hands_within_9px": self.scene.close,
                "a_hand_within_9px_of_face": self.scene.at_face,
            },
        })
    }

    pub fn print_table(&self) {
        println!("hand tracking, seeds {:?}: {}", self.seeds, distance_rule());
        let s = &self.scene;
        println!(
            "test frames {}: hands crossed in {}, within {CLOSE} px of each other in {}, a hand within {NEAR_FACE} px of the face in {}",
            s.frames, s.crossed, s.close, s.at_face
        );
        print_counts(&self.counts, &Hand::BOTH);
        for (hand, (with, fixed_counts, fixed)) in &self.reacquisition {
            let target = Hand::from_name(hand).unwrap_or(Hand::Right);
            println!(
                "re-acquisition, {hand} hand: widened circle on {} of {} frames, {} losses, {} recovered (mean {:.1} frames); \
                 fixed radius: {:.1}% correct, {} losses, {} recovered",
                with.widened_frames,
                with.frames,
                with.losses,
                with.recoveries,
                with.recovery_frames as f32 / with.recoveries.max(1) as f32,
                fixed_counts.percent(target),
                fixed.losses,
                fixed.recoveries
            );
        }
    }
}

pub fn print_counts(counts: &BTreeMap<(&'static str, &'static str), Counts>, hands: &[Hand]) {
    println!("{:<34} {:>6} {:>9} {:>6} {:>6} {:>6}", "method", "target", "correct", "L", "R", "none");
    for name in Row::TABLE.map(Row::name) {
        for &hand in hands {
            if let Some(c) = counts.get(&(name, hand.name())) {
                println!(
                    "{:<34} {:>6} {:>8.2}% {:>6} {:>6} {:>6}",
                    name,
                    hand.name(),
                    c.percent(hand),
                    c.left,
                    c.right,
                    c.neither
                );
            }
        }
    }
}
