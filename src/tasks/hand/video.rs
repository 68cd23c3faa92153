//! A second person generator, written apart from [`super::scene`] for development on frames the
//! models were not made from: grey 64×64 camera frames (not differences), a person facing the
//! camera from farther away (smaller hands, a wider body), the body swaying, the head nodding,
//! the light flickering, sensor noise, a cluttered room and a slow shadow across it. Both hands
//! move between goals drawn from their own side or, now and then, across the body, and rest a
//! while; their positions are the labels. Users' data looks like this, not like `scene`'s clean
//! difference images: it goes through the user path (`--raw`, resized to 48×48) as theirs does.

use std::path::Path;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::dataset::pixel_to_fraction;
use crate::net::rng_from_seed;
use crate::report::{write_grey_png, OutputError};

/// Frames are this many pixels a side.
pub const SIZE: usize = 64;

/// One take: camera frames and both hands' centres (pixels of the 64×64 frame, `x` the
/// column, `y` the row from the top). The right hand starts on the frame's right.
pub struct Take {
    pub frames: Vec<Vec<f32>>,
    pub right: Vec<(f32, f32)>,
    pub left: Vec<(f32, f32)>,
}

struct Mover {
    at: (f32, f32),
    goal: (f32, f32),
    rest: usize,
}

/// A hand's goals: its own side of the body mostly, the other side sometimes (crossing).
fn goal(rng: &mut ChaCha8Rng, side: f32, body_x: f32) -> (f32, f32) {
    let side = if rng.random::<f32>() < 0.2 { -side } else { side };
    let x = body_x + side * rng.random_range(2.0..20.0);
    (x.clamp(4.0, SIZE as f32 - 5.0), rng.random_range(22.0..58.0))
}

impl Mover {
    fn step(&mut self, rng: &mut ChaCha8Rng, side: f32, body_x: f32, speed: f32) {
        if self.rest > 0 {
            self.rest -= 1;
            return;
        }
        let (dx, dy) = (self.goal.0 - self.at.0, self.goal.1 - self.at.1);
        let distance = dx.hypot(dy);
        if distance < 1.0 {
            self.rest = if rng.random::<f32>() < 0.3 { rng.random_range(3..15) } else { 0 };
            self.goal = goal(rng, side, body_x);
            return;
        }
        let step = speed.min(distance);
        self.at.0 += dx / distance * step + rng.random_range(-0.3..0.3);
        self.at.1 += dy / distance * step + rng.random_range(-0.3..0.3);
    }
}

fn disc(frame: &mut [f32], (cx, cy): (f32, f32), radius: f32, value: f32) {
    let r = radius.ceil() as i64 + 1;
    for y in (cy as i64 - r).max(0)..=(cy as i64 + r).min(SIZE as i64 - 1) {
        for x in (cx as i64 - r).max(0)..=(cx as i64 + r).min(SIZE as i64 - 1) {
            let d = (x as f32 - cx).hypot(y as f32 - cy);
            // A soft edge, so a sub-pixel move changes the frame.
            let cover = (radius + 0.5 - d).clamp(0.0, 1.0);
            let i = y as usize * SIZE + x as usize;
            frame[i] += cover * (value - frame[i]);
        }
    }
}

fn ellipse(frame: &mut [f32], (cx, cy): (f32, f32), (rx, ry): (f32, f32), value: f32) {
    for (i, v) in frame.iter_mut().enumerate() {
        let (x, y) = ((i % SIZE) as f32, (i / SIZE) as f32);
        let d = ((x - cx) / rx).powi(2) + ((y - cy) / ry).powi(2);
        if d <= 1.0 {
            *v = value;
        }
    }
}

/// A thick segment (an arm), drawn as discs along it.
fn limb(frame: &mut [f32], from: (f32, f32), to: (f32, f32), width: f32, value: f32) {
    let n = ((to.0 - from.0).hypot(to.1 - from.1) * 2.0).ceil().max(1.0) as usize;
    for k in 0..=n {
        let t = k as f32 / n as f32;
        disc(frame, (from.0 + t * (to.0 - from.0), from.1 + t * (to.1 - from.1)), width, value);
    }
}

/// A seeded take of `frames` frames.
pub fn generate(frames: usize, seed: u64) -> Take {
    let mut rng = rng_from_seed(seed ^ 0x71de_0000);
    // The room: a lit wall with a gradient, fixed clutter, a slow shadow crossing it.
    let tilt = rng.random_range(-0.004..0.004);
    let mut room: Vec<f32> = (0..SIZE * SIZE).map(|i| 0.28 + tilt * (i % SIZE) as f32 + rng.random_range(-0.03..0.03)).collect();
    for _ in 0..rng.random_range(2..5) {
        let (x, y) = (rng.random_range(2.0..62.0), rng.random_range(2.0..30.0));
        disc(&mut room, (x, y), rng.random_range(1.5..4.0), rng.random_range(0.1..0.9));
    }
    let (skin, shirt) = (rng.random_range(0.7..0.85), rng.random_range(0.35..0.55));
    let hand_radius = rng.random_range(2.6..3.6);
    let speed = rng.random_range(1.2..2.6);
    let centre = rng.random_range(28.0..36.0);
    let mut right = Mover { at: (centre + 12.0, 50.0), goal: (centre + 12.0, 50.0), rest: 0 };
    let mut left = Mover { at: (centre - 12.0, 50.0), goal: (centre - 12.0, 50.0), rest: 0 };
    let (sway_period, nod_period) = (rng.random_range(40.0..90.0), rng.random_range(15.0..35.0));
    let (sway, nod) = (rng.random_range(1.0..3.5), rng.random_range(0.5..2.0));
    let shadow_speed = rng.random_range(0.1..0.4);
    let mut take = Take { frames: Vec::with_capacity(frames), right: Vec::new(), left: Vec::new() };
    for t in 0..frames {
        let t_f = t as f32;
        let body_x = centre + sway * (t_f * std::f32::consts::TAU / sway_period).sin();
        right.step(&mut rng, 1.0, body_x, speed);
        left.step(&mut rng, -1.0, body_x, speed);
        let mut frame = room.clone();
        let shadow_x = (t_f * shadow_speed) % (SIZE as f32 + 20.0) - 10.0;
        for (i, v) in frame.iter_mut().enumerate() {
            if ((i % SIZE) as f32 - shadow_x).abs() < 6.0 {
                *v *= 0.8;
            }
        }
        // Torso, then head, then arms from the shoulders and the hands on top.
        ellipse(&mut frame, (body_x, 52.0), (11.0, 16.0), shirt);
        let head = (body_x, 25.0 + nod * (t_f * std::f32::consts::TAU / nod_period).sin());
        ellipse(&mut frame, head, (5.5, 7.0), skin);
        for (shoulder, hand) in [((body_x + 9.0, 40.0), right.at), ((body_x - 9.0, 40.0), left.at)] {
            limb(&mut frame, shoulder, hand, 1.6, shirt * 0.9);
            disc(&mut frame, hand, hand_radius, skin);
        }
        let flicker = 1.0 + rng.random_range(-0.03..0.03);
        for v in &mut frame {
            *v = (*v * flicker + rng.random_range(-0.02..0.02)).clamp(0.0, 1.0);
        }
        take.frames.push(frame);
        take.right.push(right.at);
        take.left.push(left.at);
    }
    take
}

/// Writes takes as a user's folder: `frames/takeNN/FFFF.png` and `labels.csv` with
/// `frame,x,y,other_x,other_y` (the right hand, then the left, as fractions of the frame).
pub fn write_folder(dir: &Path, takes: &[Take]) -> Result<(), OutputError> {
    let mut labels = String::from("frame,x,y,other_x,other_y\n");
    for (k, take) in takes.iter().enumerate() {
        for (t, frame) in take.frames.iter().enumerate() {
            let name = format!("take{k:02}/{t:04}.png");
            write_grey_png(&dir.join("frames").join(&name), frame, SIZE, SIZE, 1)?;
            let f = |v: f32| pixel_to_fraction(v, SIZE);
            let ((rx, ry), (lx, ly)) = (take.right[t], take.left[t]);
            labels += &format!("{name},{},{},{},{}\n", f(rx), f(ry), f(lx), f(ly));
        }
    }
    let path = dir.join("labels.csv");
    std::fs::write(&path, labels).map_err(|e| OutputError::new(&path, e))
}
