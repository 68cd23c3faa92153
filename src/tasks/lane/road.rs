//! Seeded road sequences: 30×32 grey frames on the [−1, 1] scale, as if from a camera on the
//! side of a car pointed down and slightly ahead, sampled at 4–5 frames a second.
//!
//! The road is mid-grey (≈ 0) with a fresh fine texture each frame (the car moves several
//! metres between frames, so texture does not persist). The lane marking is a bright, slightly
//! slanted stripe, thinner toward the top (farther away); its column in row [`LABEL_ROW`] is the
//! label. It drifts smoothly as the car wanders in its lane: the lateral velocity is a damped
//! random walk, so the marking moves well under a pixel a frame and never jumps. Every
//! sequence starts at a random column (6–26), slope, width and brightness: these are the
//! paper's random translations of the training images.
//!
//! Every distractor is drawn from its own random stream, so a scene with one distractor and a
//! scene with all of them share the same road and the same realisation of that distractor; this
//! is what makes the per-distractor figures comparable. None of them looks like the marking *and*
//! moves like it: extra markings appear for a few frames at another place and slope and move on
//! their own; road edges are steps, and jump when the road widens or a driveway passes.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::data::LaneSequence;
use crate::net::rng_from_seed;

pub const ROWS: usize = 30;
pub const COLS: usize = 32;
pub const PIXELS: usize = ROWS * COLS;
/// The row whose marking position is the label (the paper's row 20).
pub const LABEL_ROW: usize = 20;
/// Fine road texture present in every frame (standard deviation on the [−1, 1] scale).
const TEXTURE: f32 = 0.04;

/// The city-street distractors, each switchable with a strength (1 = the test strength).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Distractor {
    /// A curb or verge beyond a step edge some 10–16 px from the marking, present in segments
    /// of a few frames and moving to a new offset between segments.
    RoadEdge,
    /// An old or extra marking at another place and slope that appears for 3–8 frames and
    /// drifts on its own.
    ExtraMarking,
    /// A dark or light car crossing the upper image at 5–9 px a frame.
    PassingCar,
    /// The own car's body reflected at one side edge, flickering frame to frame.
    Reflection,
    /// Shadow bands sweeping down the image, and sudden global brightness changes that last a
    /// few frames.
    Shadow,
    /// Per-pixel Gaussian sensor noise (σ = 0.3 at strength 1).
    Noise,
}

impl Distractor {
    pub const ALL: [Distractor; 6] = [
        Distractor::RoadEdge,
        Distractor::ExtraMarking,
        Distractor::PassingCar,
        Distractor::Reflection,
        Distractor::Shadow,
        Distractor::Noise,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Distractor::RoadEdge => "road_edge",
            Distractor::ExtraMarking => "extra_marking",
            Distractor::PassingCar => "passing_car",
            Distractor::Reflection => "reflection",
            Distractor::Shadow => "shadow",
            Distractor::Noise => "noise",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// Which distractors a split has, and how strong each is (0 = off).
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    strengths: [f32; Distractor::ALL.len()],
}

impl Scene {
    /// The marking on textured road and nothing else.
    pub fn clean() -> Self {
        Scene { strengths: [0.0; Distractor::ALL.len()] }
    }

    pub fn with(mut self, distractor: Distractor, strength: f32) -> Self {
        self.strengths[distractor.index()] = strength.max(0.0);
        self
    }

    pub fn strength(&self, distractor: Distractor) -> f32 {
        self.strengths[distractor.index()]
    }

    /// Training split: road edges at full strength (every street has them), sensor noise and
    /// shadows with brightness changes at half strength; no cars, extra markings or
    /// reflections.
    pub fn training() -> Self {
        Scene::clean().with(Distractor::Noise, 0.5).with(Distractor::Shadow, 0.5).with(Distractor::RoadEdge, 1.0)
    }

    /// Test split: every distractor at full strength.
    pub fn test() -> Self {
        Distractor::ALL.into_iter().fold(Scene::clean(), |s, d| s.with(d, 1.0))
    }

    /// One distractor alone at full strength (for the per-type figures).
    pub fn only(distractor: Distractor) -> Self {
        Scene::clean().with(distractor, 1.0)
    }

    /// `name=strength` pairs of the distractors that are on.
    pub fn describe(&self) -> Vec<(&'static str, f32)> {
        Distractor::ALL.into_iter().filter(|d| self.strength(*d) > 0.0).map(|d| (d.name(), self.strength(d))).collect()
    }
}

/// `sequences` sequences of `frames` frames each.
pub fn generate(scene: &Scene, sequences: usize, frames: usize, seed: u64) -> Vec<LaneSequence> {
    (0..sequences).map(|i| generate_one(scene, frames, seed.wrapping_mul(1_000_003).wrapping_add(i as u64))).collect()
}

/// The marking's geometry in one frame.
#[derive(Clone, Copy, Debug)]
struct Stripe {
    /// Column of the centre in [`LABEL_ROW`] (column centres are at 0, 1, …, 31).
    x: f32,
    /// Columns per row (positive: leans right toward the bottom).
    slope: f32,
    /// Width in [`LABEL_ROW`], in columns; scales with the row (perspective).
    width: f32,
    brightness: f32,
}

impl Stripe {
    fn center(&self, row: usize) -> f32 {
        self.x + self.slope * (row as f32 - LABEL_ROW as f32)
    }

    fn half_width(&self, row: usize) -> f32 {
        0.5 * self.width * (0.55 + 0.45 * row as f32 / LABEL_ROW as f32)
    }

    /// Paints the stripe with anti-aliased edges over `image`.
    fn draw(&self, image: &mut [f32]) {
        for row in 0..ROWS {
            let (c, h) = (self.center(row), self.half_width(row));
            for col in 0..COLS {
                let cover = coverage(col, c - h, c + h);
                if cover > 0.0 {
                    let v = &mut image[row * COLS + col];
                    *v += cover * (self.brightness - *v);
                }
            }
        }
    }
}

/// Share of pixel `col` (spanning col ± 0.5) inside `[a, b]`.
fn coverage(col: usize, a: f32, b: f32) -> f32 {
    let (lo, hi) = (col as f32 - 0.5, col as f32 + 0.5);
    (b.min(hi) - a.max(lo)).clamp(0.0, 1.0)
}

fn stream(seed: u64, distractor: Option<Distractor>) -> ChaCha8Rng {
    let tag = distractor.map_or(0, |d| d.index() as u64 + 1);
    rng_from_seed(seed ^ tag.wrapping_mul(0x9e37_79b9_7f4a_7c15))
}

fn generate_one(scene: &Scene, frames: usize, seed: u64) -> LaneSequence {
    let mut rng = stream(seed, None);
    let road = rng.random_range(-0.12f32..0.12);
    let path = marking_path(&mut rng, frames);
    let mut layers: Vec<(Distractor, f32, ChaCha8Rng)> = Distractor::ALL
        .into_iter()
        .filter(|d| scene.strength(*d) > 0.0)
        .map(|d| (d, scene.strength(d), stream(seed, Some(d))))
        .collect();
    let mut events: Vec<Event> = layers.iter().map(|_| Event::None).collect();

    let mut out = LaneSequence { frames: Vec::with_capacity(frames), labels: Vec::with_capacity(frames) };
    for stripe in &path {
        let mut image = vec![road; PIXELS];
        stripe.draw(&mut image);
        for ((d, strength, r), event) in layers.iter_mut().zip(events.iter_mut()) {
            apply(*d, *strength, r, event, stripe, road, &mut image);
        }
        for v in &mut image {
            *v = (*v + TEXTURE * rng.sample::<f32, _>(StandardNormal)).clamp(-1.0, 1.0);
        }
        out.frames.push(image);
        out.labels.push(Some(stripe.x));
    }
    out
}

/// The marking over a sequence: a random start, width and brightness; lateral velocity is a
/// damped random walk (≈ 0.3 px a frame typical), bounced off the lane's limits; the slope
/// wanders slowly.
fn marking_path(rng: &mut ChaCha8Rng, frames: usize) -> Vec<Stripe> {
    let mut stripe = Stripe {
        x: rng.random_range(6.0..26.0),
        slope: rng.random_range(-0.25..0.25),
        width: rng.random_range(2.5..3.5),
        brightness: rng.random_range(0.7..0.95),
    };
    let mut velocity: f32 = rng.random_range(-0.4..0.4);
    let mut path = Vec::with_capacity(frames);
    for _ in 0..frames {
        path.push(stripe);
        velocity = 0.85 * velocity + rng.random_range(-0.15..0.15);
        stripe.x += velocity;
        if !(4.0..=27.0).contains(&stripe.x) {
            stripe.x = stripe.x.clamp(4.0, 27.0);
            velocity = -velocity;
        }
        stripe.slope = (stripe.slope + rng.random_range(-0.02..0.02)).clamp(-0.3, 0.3);
    }
    path
}

/// What a distractor is doing now; each lasts a number of frames.
#[derive(Clone, Debug)]
enum Event {
    None,
    /// Road edge at `offset` columns from the marking, on the side given by the sign.
    Edge {
        offset: f32,
        level: f32,
        left: usize,
    },
    Gap {
        left: usize,
    },
    Marking {
        stripe: Stripe,
        velocity: f32,
        left: usize,
    },
    Car {
        x: f32,
        speed: f32,
        width: f32,
        bottom: usize,
        body: f32,
    },
    Brightness {
        offset: f32,
        left: usize,
    },
    /// The own car's body: fixed for the sequence.
    Body {
        left_side: bool,
        width: f32,
        top: usize,
        bottom: usize,
    },
}

fn apply(d: Distractor, strength: f32, rng: &mut ChaCha8Rng, event: &mut Event, stripe: &Stripe, road: f32, image: &mut [f32]) {
    match d {
        Distractor::RoadEdge => road_edge(strength, rng, event, stripe, image),
        Distractor::ExtraMarking => extra_marking(strength, rng, event, stripe, image),
        Distractor::PassingCar => passing_car(strength, rng, event, road, image),
        Distractor::Reflection => reflection(strength, rng, event, image),
        Distractor::Shadow => shadow(strength, rng, event, image),
        Distractor::Noise => image.iter_mut().for_each(|v| *v += 0.3 * strength * rng.sample::<f32, _>(StandardNormal)),
    }
}

fn road_edge(strength: f32, rng: &mut ChaCha8Rng, event: &mut Event, stripe: &Stripe, image: &mut [f32]) {
    let next = match event {
        Event::Edge { left: 0, .. } | Event::Gap { left: 0 } | Event::None => {
            if rng.random_bool(0.7) {
                let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                let level = if rng.random_bool(0.5) { 0.5 } else { -0.5 };
                Event::Edge { offset: side * rng.random_range(10.0..16.0), level, left: rng.random_range(4..10) }
            } else {
                Event::Gap { left: rng.random_range(2..5) }
            }
        }
        Event::Edge { offset, level, left } => Event::Edge { offset: *offset, level: *level, left: *left - 1 },
        Event::Gap { left } => Event::Gap { left: *left - 1 },
        _ => Event::None,
    };
    *event = next;
    if let Event::Edge { offset, level, .. } = *event {
        for row in 0..ROWS {
            let edge = stripe.center(row) + offset;
            for col in 0..COLS {
                // Share of the pixel beyond the edge, on the far side from the marking.
                let beyond =
                    if offset > 0.0 { coverage(col, edge, f32::INFINITY) } else { coverage(col, f32::NEG_INFINITY, edge) };
                let lip = coverage(col, edge - 0.5, edge + 0.5);
                image[row * COLS + col] += strength * (beyond * level + 0.4 * lip);
            }
        }
    }
}

fn extra_marking(strength: f32, rng: &mut ChaCha8Rng, event: &mut Event, stripe: &Stripe, image: &mut [f32]) {
    if let Event::Marking { stripe: extra, velocity, left } = event {
        if *left == 0 {
            *event = Event::None;
        } else {
            extra.x += *velocity;
            *left -= 1;
        }
    }
    if matches!(event, Event::None) && rng.random_bool(0.15) {
        let mut x = rng.random_range(2.0..30.0);
        if (x - stripe.x).abs() < 6.0 {
            x = if stripe.x > 16.0 { stripe.x - rng.random_range(6.0..12.0) } else { stripe.x + rng.random_range(6.0..12.0) };
        }
        let extra = Stripe {
            x,
            slope: rng.random_range(-0.5..0.5),
            width: rng.random_range(1.5..3.0),
            brightness: strength * rng.random_range(0.6..0.95),
        };
        *event = Event::Marking { stripe: extra, velocity: rng.random_range(-1.0..1.0), left: rng.random_range(2..8) };
    }
    if let Event::Marking { stripe: extra, .. } = event {
        extra.draw(image);
    }
}

fn passing_car(strength: f32, rng: &mut ChaCha8Rng, event: &mut Event, road: f32, image: &mut [f32]) {
    if let Event::Car { x, speed, width, .. } = event {
        *x += *speed;
        if *x - *width > COLS as f32 || *x + *width < -(COLS as f32) {
            *event = Event::None;
        }
    }
    if matches!(event, Event::None) && rng.random_bool(0.1) {
        let width = rng.random_range(10.0..16.0);
        let from_left = rng.random_bool(0.5);
        let speed = rng.random_range(5.0..9.0);
        let body = if rng.random_bool(0.5) { -0.75 } else { 0.75 };
        *event = Event::Car {
            x: if from_left { -width } else { COLS as f32 },
            speed: if from_left { speed } else { -speed },
            width,
            bottom: rng.random_range(12..22),
            body,
        };
    }
    if let Event::Car { x, width, bottom, body, .. } = *event {
        for row in 0..bottom {
            // A window strip near the top and a dark tyre line at the bottom.
            let shade = if row + 2 >= bottom {
                -0.9
            } else if row < 4 {
                0.3
            } else {
                body
            };
            for col in 0..COLS {
                let cover = coverage(col, x, x + width);
                let v = &mut image[row * COLS + col];
                *v += cover * strength * (shade - road);
            }
        }
    }
}

fn reflection(strength: f32, rng: &mut ChaCha8Rng, event: &mut Event, image: &mut [f32]) {
    if matches!(event, Event::None) {
        *event = Event::Body {
            left_side: rng.random_bool(0.5),
            width: rng.random_range(2.0..5.0),
            top: rng.random_range(0..10),
            bottom: rng.random_range(20..ROWS),
        };
    }
    let Event::Body { left_side, width, top, bottom } = *event else { return };
    // The intensity flickers frame to frame with the light on the car's side.
    if !rng.random_bool(0.6) {
        return;
    }
    let intensity = strength * rng.random_range(0.4..1.0);
    for row in top..bottom {
        let reach = width * (1.0 - 0.5 * ((row - top) as f32 / (bottom - top) as f32 - 0.5).abs());
        for col in 0..COLS {
            let cover =
                if left_side { coverage(col, -0.5, reach - 0.5) } else { coverage(col, COLS as f32 - reach - 0.5, COLS as f32) };
            image[row * COLS + col] += cover * intensity;
        }
    }
}

fn shadow(strength: f32, rng: &mut ChaCha8Rng, event: &mut Event, image: &mut [f32]) {
    match event {
        Event::Brightness { left: 0, .. } => *event = Event::None,
        Event::Brightness { left, .. } => *left -= 1,
        _ => {}
    }
    if matches!(event, Event::None) && rng.random_bool(0.12) {
        let offset = if rng.random_bool(0.5) { 0.3 } else { -0.3 };
        *event = Event::Brightness { offset: strength * offset, left: rng.random_range(2..7) };
    }
    if let Event::Brightness { offset, .. } = *event {
        image.iter_mut().for_each(|v| *v += offset);
    }
    // A pole or tree shadow crosses about one frame in three; it is a band across the road at
    // a random height and angle, darkening what it covers.
    if rng.random_bool(0.35) {
        let row0 = rng.random_range(-5.0..ROWS as f32 + 5.0);
        let tilt = rng.random_range(-0.6..0.6);
        let half = rng.random_range(1.5..3.0);
        let darken = 0.5 * strength;
        for row in 0..ROWS {
            for col in 0..COLS {
                let dist = row as f32 - (row0 + tilt * (col as f32 - COLS as f32 / 2.0));
                if dist.abs() < half {
                    let v = &mut image[row * COLS + col];
                    *v = -1.0 + (*v + 1.0) * (1.0 - darken);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_frames_and_labels_in_range() {
        let a = generate(&Scene::test(), 2, 20, 7);
        let b = generate(&Scene::test(), 2, 20, 7);
        assert_eq!(a, b);
        for seq in &a {
            for (frame, label) in seq.frames.iter().zip(&seq.labels) {
                assert_eq!(frame.len(), PIXELS);
                assert!(frame.iter().all(|v| (-1.0..=1.0).contains(v)));
                assert!(label.is_some_and(|x| (4.0..=27.0).contains(&x)));
            }
        }
    }

    #[test]
    fn a_distractor_alone_shares_the_road_with_the_clean_scene() {
        let clean = generate(&Scene::clean(), 1, 60, 3);
        let car = generate(&Scene::only(Distractor::PassingCar), 1, 60, 3);
        assert_eq!(clean[0].labels, car[0].labels);
        let changed = clean[0].frames.iter().zip(&car[0].frames).filter(|(a, b)| a != b).count();
        assert!(changed > 5 && changed < 60, "{changed} of 60 frames have a car");
    }

    #[test]
    fn the_marking_is_brightest_at_its_label() {
        let seq = &generate(&Scene::clean(), 1, 5, 11)[0];
        for (frame, label) in seq.frames.iter().zip(&seq.labels) {
            let row = &frame[LABEL_ROW * COLS..(LABEL_ROW + 1) * COLS];
            let peak = row.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map(|(i, _)| i as f32);
            assert!(peak.zip(*label).is_some_and(|(p, x)| (p - x).abs() <= 1.5), "peak {peak:?}, label {label:?}");
        }
    }
}
