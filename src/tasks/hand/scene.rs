//! Seeded 48×48 difference-image sequences of a person facing the camera.
//!
//! The scene is rendered as an intensity image each frame (background with static texture and
//! flickering patches, a textured torso, a head with a face, two arms from the shoulders, two
//! textured hands), with sensor noise; the network sees `min(1, GAIN·|I(t) − I(t−1)|)`, as the
//! paper's inputs were frame-to-frame differences. Anything that does not move vanishes, so
//! a hand is visible only while it moves: hands always move at between [`MIN_STEP`] and
//! [`MAX_STEP`] pixels a frame.
//!
//! "Left" and "right" name the hand on the image's left or right at rest (the person's right
//! and left hands). Coordinates are pixels: `x` the column, `y` the row from the top, pixel
//! centres at whole numbers (as the readout and the salient mask count them).

use rand::Rng;
use rand_distr::StandardNormal;

use crate::net::rng_from_seed;

pub const SIDE: usize = 48;
pub const PIXELS: usize = SIDE * SIDE;
pub const HAND_RADIUS: f32 = 3.0;
/// Hand speed bounds in pixels a frame (at 10 frames a second: 8 to 30 pixels a second).
pub const MIN_STEP: f32 = 0.8;
pub const MAX_STEP: f32 = 3.0;
const GAIN: f32 = 2.5;
const NOISE: f32 = 0.02;
const HEAD: (f32, f32) = (24.0, 11.0);
const HEAD_RADIUS: f32 = 5.5;
const SHOULDER_DX: f32 = 8.5;
const SHOULDER_Y: f32 = 20.0;
const ARM_HALF_WIDTH: f32 = 1.1;
/// Hands steer apart when their centres come closer than this (people rarely clap while
/// gesturing); they still pass each other and cross.
const KEEP_APART: f32 = 14.0;
/// A nod or head turn lasts this many frames; one starts on average every NOD_EVERY / 2.
const NOD_FRAMES: usize = 8;
const NOD_EVERY: u32 = 40;
/// Where a hand may be: columns and rows.
const REACH_X: (f32, f32) = (5.0, 43.0);
const REACH_Y: (f32, f32) = (9.0, 44.0);

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Hand {
    Left,
    Right,
}

impl Hand {
    pub const BOTH: [Hand; 2] = [Hand::Left, Hand::Right];

    pub fn name(self) -> &'static str {
        match self {
            Hand::Left => "left",
            Hand::Right => "right",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::BOTH.into_iter().find(|h| h.name() == name)
    }

    /// −1 for the image's left, +1 for its right.
    fn side(self) -> f32 {
        match self {
            Hand::Left => -1.0,
            Hand::Right => 1.0,
        }
    }

    fn index(self) -> usize {
        match self {
            Hand::Left => 0,
            Hand::Right => 1,
        }
    }
}

/// A rendered sequence: difference frames and, per frame, each hand's centre.
#[derive(Clone, Debug)]
pub struct Sequence {
    pub frames: Vec<Vec<f32>>,
    pub left: Vec<(f32, f32)>,
    pub right: Vec<(f32, f32)>,
}

impl Sequence {
    pub fn hand(&self, hand: Hand) -> &[(f32, f32)] {
        match hand {
            Hand::Left => &self.left,
            Hand::Right => &self.right,
        }
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
}

/// Which parts move.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Motion {
    /// Training: only this hand (and its arm) moves.
    Only(Hand),
    /// Test: both hands, the body and the head move; hands cross and visit the face.
    Everything,
}

/// A point that wanders between random waypoints at a random speed per leg.
#[derive(Clone, Copy, Debug)]
struct Mover {
    at: (f32, f32),
    velocity: (f32, f32),
    goal: (f32, f32),
    speed: f32,
    /// Column and row ranges the point stays in.
    bounds: ((f32, f32), (f32, f32)),
}

impl Mover {
    /// One frame toward the goal, steering away from `avoid` (the other hand) when near it.
    fn advance(
        &mut self,
        rng: &mut impl Rng,
        avoid: Option<(f32, f32)>,
        pick_goal: &mut dyn FnMut(&mut dyn rand::RngCore) -> (f32, f32),
    ) {
        let (dx, dy) = (self.goal.0 - self.at.0, self.goal.1 - self.at.1);
        let dist = (dx * dx + dy * dy).sqrt();
        if dist < 2.0 {
            self.goal = pick_goal(rng);
            self.speed = rng.random_range(MIN_STEP..MAX_STEP);
        }
        let (dx, dy) = (self.goal.0 - self.at.0, self.goal.1 - self.at.1);
        let dist = (dx * dx + dy * dy).sqrt().max(1e-3);
        // Smooth turns: the velocity eases toward the goal direction; speed stays in bounds.
        let mut want = (dx / dist * self.speed, dy / dist * self.speed);
        if let Some((ox, oy)) = avoid {
            let (ax, ay) = (self.at.0 - ox, self.at.1 - oy);
            let d = ax.hypot(ay).max(1e-3);
            if d < KEEP_APART {
                let push = 2.0 * MAX_STEP * (1.0 - d / KEEP_APART);
                want = (want.0 + ax / d * push, want.1 + ay / d * push);
            }
        }
        let v = (0.6 * self.velocity.0 + 0.4 * want.0, 0.6 * self.velocity.1 + 0.4 * want.1);
        let norm = (v.0 * v.0 + v.1 * v.1).sqrt().max(1e-3);
        let s = norm.clamp(MIN_STEP, MAX_STEP);
        self.velocity = (v.0 / norm * s, v.1 / norm * s);
        // Bounce off the bounds rather than stop there: a hand that stops is invisible.
        let ((x0, x1), (y0, y1)) = self.bounds;
        let (x, y) = (self.at.0 + self.velocity.0, self.at.1 + self.velocity.1);
        if !(x0..=x1).contains(&x) {
            self.velocity.0 = -self.velocity.0;
        }
        if !(y0..=y1).contains(&y) {
            self.velocity.1 = -self.velocity.1;
        }
        self.at = (x.clamp(x0, x1), y.clamp(y0, y1));
    }
}

/// A waypoint for `hand`: mostly on its own side (6 px or more from the midline), with
/// probability `cross` across the body, with probability `face` at the face.
fn hand_goal(rng: &mut dyn rand::RngCore, hand: Hand, cross: f64, face: f64) -> (f32, f32) {
    let u: f64 = rng.random();
    if u < face {
        // Beside the face on the hand's own side, or over it.
        return (HEAD.0 + hand.side() * rng.random_range(0.0..8.0), HEAD.1 + rng.random_range(-2.0..8.0));
    }
    let side = if u < face + cross { -hand.side() } else { hand.side() };
    let x = 24.0 + side * rng.random_range(6.0..(REACH_X.1 - 24.0));
    (x, rng.random_range(14.0..REACH_Y.1))
}

/// Where a hand starts: on its own side, at chest height.
fn rest(hand: Hand, rng: &mut impl Rng) -> (f32, f32) {
    (24.0 + hand.side() * rng.random_range(10.0..16.0), rng.random_range(26.0..38.0))
}

/// Fixed per-sequence appearance: background texture and flicker patches.
struct Stage {
    background: Vec<f32>,
    /// (row0, col0, rows, cols): patches whose brightness jumps now and then (a screen, leaves).
    patches: Vec<(usize, usize, usize, usize)>,
    patch_level: Vec<f32>,
}

impl Stage {
    fn new(rng: &mut impl Rng) -> Self {
        let (fx, fy, phase) = (rng.random_range(0.2..0.6), rng.random_range(0.2..0.6), rng.random_range(0.0..6.3));
        let background = (0..PIXELS)
            .map(|i| {
                let (r, c) = ((i / SIDE) as f32, (i % SIDE) as f32);
                0.25 + 0.1 * (c * fx + phase).sin() * (r * fy).cos()
            })
            .collect();
        let patches: Vec<_> = (0..3)
            .map(|_| {
                let (rows, cols) = (rng.random_range(3..7), rng.random_range(3..7));
                // Near the image's edges, mostly off the person.
                let col0 = if rng.random_bool(0.5) { rng.random_range(0..6) } else { SIDE - cols - rng.random_range(0..6) };
                (rng.random_range(0..SIDE - rows), col0, rows, cols)
            })
            .collect();
        let patch_level = patches.iter().map(|_| rng.random_range(0.1..0.6)).collect();
        Stage { background, patches, patch_level }
    }

    fn flicker(&mut self, rng: &mut impl Rng) {
        for level in &mut self.patch_level {
            if rng.random_bool(0.08) {
                *level = rng.random_range(0.1..0.6);
            }
        }
    }
}

/// Pose of the person in one frame.
#[derive(Clone, Copy, Debug)]
struct Pose {
    body: (f32, f32),
    head: (f32, f32),
    hands: [(f32, f32); 2],
}

fn render(stage: &Stage, pose: &Pose, noise: &mut impl FnMut() -> f32) -> Vec<f32> {
    let mut img = stage.background.clone();
    for (&(r0, c0, rows, cols), &level) in stage.patches.iter().zip(&stage.patch_level) {
        for r in r0..r0 + rows {
            for c in c0..c0 + cols {
                img[r * SIDE + c] = level;
            }
        }
    }
    let (bx, by) = pose.body;
    let shoulders = [(24.0 - SHOULDER_DX + bx, SHOULDER_Y + by), (24.0 + SHOULDER_DX + bx, SHOULDER_Y + by)];
    for (i, px) in img.iter_mut().enumerate() {
        let (y, x) = ((i / SIDE) as f32, (i % SIDE) as f32);
        // Torso: shoulders to the bottom edge, with striped clothes.
        let (tx, ty) = (x - 24.0 - bx, y - SHOULDER_Y - by);
        let half = SHOULDER_DX + 1.0 + 0.08 * ty.max(0.0);
        if ty > -1.5 && tx.abs() < half {
            *px = 0.42 + 0.12 * (ty * 1.3).sin() + 0.05 * (tx * 0.9).cos();
        }
        let (hx, hy) = (x - HEAD.0 - pose.head.0, y - HEAD.1 - pose.head.1);
        if hx * hx + hy * hy < HEAD_RADIUS * HEAD_RADIUS {
            let eye = ((hx.abs() - 2.0).powi(2) + (hy + 1.0).powi(2)) < 1.2;
            let mouth = hy > 2.0 && hy < 3.0 && hx.abs() < 2.0;
            *px = if eye || mouth { 0.3 } else { 0.72 + 0.04 * hy };
        }
        for (&(sx, sy), &(hx, hy)) in shoulders.iter().zip(&pose.hands) {
            let (t, d) = segment_distance((x, y), (sx, sy), (hx, hy));
            if d < ARM_HALF_WIDTH {
                *px = 0.5 + 0.15 * (t * 9.0).sin();
            }
        }
        // Hands last: in front of everything, the right hand in front of the left.
        for &(hx, hy) in &pose.hands {
            let (u, v) = (x - hx, y - hy);
            let d = (u * u + v * v).sqrt();
            if d < HAND_RADIUS + 0.5 {
                let edge = (HAND_RADIUS + 0.5 - d).min(1.0);
                let skin = 0.88 + 0.1 * (u * 1.7 + v * 0.9).sin();
                *px = *px * (1.0 - edge) + skin * edge;
            }
        }
    }
    img.iter_mut().for_each(|p| *p += noise());
    img
}

/// Position along the segment (0..1) and distance from `p` to the segment `a`–`b`.
fn segment_distance(p: (f32, f32), a: (f32, f32), b: (f32, f32)) -> (f32, f32) {
    let (vx, vy) = (b.0 - a.0, b.1 - a.1);
    let len2 = (vx * vx + vy * vy).max(1e-6);
    let t = (((p.0 - a.0) * vx + (p.1 - a.1) * vy) / len2).clamp(0.0, 1.0);
    let (dx, dy) = (p.0 - a.0 - t * vx, p.1 - a.1 - t * vy);
    (t, (dx * dx + dy * dy).sqrt())
}

/// `frames` difference frames with the given motion, from `seed`.
pub fn generate(motion: Motion, frames: usize, seed: u64) -> Sequence {
    let mut rng = rng_from_seed(seed);
    let mut noise_rng = rng_from_seed(seed ^ 0x006e_6f69_7365);
    let mut noise = move || NOISE * noise_rng.sample::<f32, _>(StandardNormal);
    let mut stage = Stage::new(&mut rng);
    let mut hands = Hand::BOTH.map(|h| {
        let at = rest(h, &mut rng);
        Mover { at, velocity: (0.0, 0.0), goal: at, speed: MIN_STEP, bounds: (REACH_X, REACH_Y) }
    });
    let (cross, face) = match motion {
        Motion::Only(_) => (0.2, 0.15),
        Motion::Everything => (0.05, 0.06),
    };
    // The body's mover runs in units of a tenth of a pixel, so it sways at under half a pixel a frame.
    let mut body =
        Mover { at: (0.0, 0.0), velocity: (0.0, 0.0), goal: (0.0, 0.0), speed: MIN_STEP, bounds: ((-20.0, 20.0), (-10.0, 10.0)) };
    // Frames left in the current nod (the head dips and comes back) or head turn.
    let (mut nod, mut turn) = (0usize, 0usize);
    let mut pose = Pose { body: (0.0, 0.0), head: (0.0, 0.0), hands: [hands[0].at, hands[1].at] };
    let mut previous = render(&stage, &pose, &mut noise);
    let mut seq = Sequence { frames: Vec::with_capacity(frames), left: Vec::new(), right: Vec::new() };
    for _ in 0..frames {
        for hand in Hand::BOTH {
            if motion == Motion::Only(hand) || motion == Motion::Everything {
                let other = hands[1 - hand.index()].at;
                hands[hand.index()].advance(&mut rng, Some(other), &mut |r| hand_goal(r, hand, cross, face));
            }
        }
        if motion == Motion::Everything {
            // The body sways up to two pixels and the head with it; now and then the head nods
            // or turns (a 1.5-pixel excursion and back over NOD_FRAMES).
            body.advance(&mut rng, None, &mut |r| (r.random_range(-20.0..20.0), r.random_range(-10.0..10.0)));
            let sway = (body.at.0 * 0.1, body.at.1 * 0.1);
            if nod == 0 && turn == 0 {
                match rng.random_range(0..NOD_EVERY) {
                    0 => nod = NOD_FRAMES,
                    1 => turn = NOD_FRAMES,
                    _ => {}
                }
            }
            let excursion = |left: usize| 1.5 * (std::f32::consts::PI * left as f32 / NOD_FRAMES as f32).sin();
            pose.body = sway;
            pose.head = (sway.0 + excursion(turn), sway.1 + excursion(nod));
            (nod, turn) = (nod.saturating_sub(1), turn.saturating_sub(1));
        }
        pose.hands = [hands[0].at, hands[1].at];
        stage.flicker(&mut rng);
        let current = render(&stage, &pose, &mut noise);
        seq.frames.push(current.iter().zip(&previous).map(|(a, b)| (GAIN * (a - b).abs()).min(1.0)).collect());
        seq.left.push(hands[0].at);
        seq.right.push(hands[1].at);
        previous = current;
    }
    seq
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_sequence_and_labels_stay_in_reach() {
        let a = generate(Motion::Everything, 40, 3);
        let b = generate(Motion::Everything, 40, 3);
        assert_eq!(a.frames, b.frames);
        assert_eq!(a.left, b.left);
        for &(x, y) in a.left.iter().chain(&a.right) {
            assert!((REACH_X.0..=REACH_X.1).contains(&x) && (REACH_Y.0..=REACH_Y.1).contains(&y));
        }
        assert_ne!(a.frames, generate(Motion::Everything, 40, 4).frames);
    }

    #[test]
    fn in_training_only_the_target_hand_moves() {
        let seq = generate(Motion::Only(Hand::Right), 30, 5);
        assert!(seq.left.windows(2).all(|w| w[0] == w[1]));
        assert!(seq.right.windows(2).all(|w| w[0] != w[1]));
        // Motion energy sits around the moving hand: far from it, only noise and flicker.
        let frame = &seq.frames[10];
        let (hx, hy) = seq.right[10];
        let near: f32 = (0..PIXELS)
            .filter(|&i| ((i % SIDE) as f32 - hx).hypot((i / SIDE) as f32 - hy) < HAND_RADIUS + 1.0)
            .map(|i| frame[i])
            .sum();
        assert!(near > 2.0, "hand difference energy {near}");
    }
}
