//! The saliency role: one target tracked through an a-priori expectation, a salient region
//! around where it was last seen.

use super::kernels::all_zero;
use super::task::{Report, TaskNet};
use super::{Axis, Calibration, Input, ModelError, Readout, Shape, StateError, TaskOutput};
use crate::net::Window;

/// The a-priori expectation: the target will be near where it was, and nearer is likelier.
/// Inputs within the circle's core (a share `core` of its radius) around the last position
/// are untouched; from there to the radius they fade to the background (a raised-cosine
/// falloff); outside they are the background. The falloff is what keeps the track on the
/// nearer of two moving blobs when both are inside the circle: with a hard edge the other hand
/// entering the circle weighed as much as the target and the track swapped to it (BENCHMARKS.md,
/// `## Hand`).
///
/// Re-acquisition: the track counts as lost on a frame whose weaker axis's strongest output
/// unit is below `lost_peak` (the network sees no clear target in the circle; measured to
/// separate "target in the circle" from "target outside" far better than the fit error). A
/// lost frame keeps the last position and widens the circle by `growth` pixels, up to
/// `max_radius`; a seen frame moves the track to the estimate and shrinks the circle back to
/// `radius`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Saliency {
    /// Radius in pixels while the track is good (from frame rate and target size).
    pub radius: f32,
    /// Share of the radius seen at full weight (1: a hard-edged circle).
    pub core: f32,
    pub max_radius: f32,
    pub growth: f32,
    pub lost_peak: f32,
}

/// Where the target was last seen, and how wide the salient circle is now.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Track {
    pub x: f32,
    pub y: f32,
    pub radius: f32,
}

/// Another target's last position: a region that avoids it gives up the part of the frame
/// nearer to it than to the region's own centre (the two tracks split the frame along their
/// perpendicular bisector), so that target's blob cannot pull this track while the other track
/// is on it. `edge`: the width in pixels over which the weight ramps from 0 to 1 across the
/// bisector (0: a hard split).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Avoid {
    pub x: f32,
    pub y: f32,
    pub edge: f32,
}

impl Avoid {
    /// The weight of the pixel at (`col`, `row`) for a region centred at `t`: 1 on `t`'s side of
    /// the bisector, 0 on the other's, a linear ramp `edge` wide across it; 1 everywhere when
    /// the two centres coincide (no side to give up).
    pub fn weight(&self, t: &Track, col: f32, row: f32) -> f32 {
        self.split(t).map_or(1.0, |split| split.weight(col, row))
    }

    /// The bisector between `t` and this position, `None` when they coincide.
    fn split(&self, t: &Track) -> Option<Split> {
        let (ux, uy) = (t.x - self.x, t.y - self.y);
        let gap = ux.hypot(uy);
        (gap > 0.0).then(|| {
            let (nx, ny) = (ux / gap, uy / gap);
            Split { nx, ny, offset: 0.5 * ((t.x + self.x) * nx + (t.y + self.y) * ny), edge: self.edge }
        })
    }
}

/// A bisector, worked out once per region: a pixel's signed distance from it (positive toward
/// the region's own centre) is `nx·col + ny·row − offset`.
#[derive(Clone, Copy, Debug)]
struct Split {
    nx: f32,
    ny: f32,
    offset: f32,
    edge: f32,
}

impl Split {
    fn weight(&self, col: f32, row: f32) -> f32 {
        let s = self.nx * col + self.ny * row - self.offset;
        if self.edge > 0.0 {
            (0.5 + s / self.edge).clamp(0.0, 1.0)
        } else if s > 0.0 {
            1.0
        } else if s < 0.0 {
            0.0
        } else {
            0.5
        }
    }
}

/// A salient region's bounding box and its weights there, row by row.
#[derive(Clone, Debug, PartialEq)]
pub struct Region {
    pub window: Window,
    pub weights: Vec<f32>,
}

impl Region {
    /// This region, centred at `t`, giving up the side of `avoid`: each weight times
    /// [`Avoid::weight`].
    pub fn avoiding(mut self, t: &Track, avoid: &Avoid) -> Region {
        let Some(split) = avoid.split(t) else { return self };
        let width = self.window.cols.len().max(1);
        for (row, ws) in self.window.rows.clone().zip(self.weights.chunks_exact_mut(width)) {
            for (col, w) in self.window.cols.clone().zip(ws) {
                if *w > 0.0 {
                    *w *= split.weight(col as f32, row as f32);
                }
            }
        }
        self
    }

    /// The weights as a whole frame of `len` inputs (0 beyond the box).
    pub fn scatter(&self, len: usize) -> Vec<f32> {
        let mut all = vec![0.0; len];
        let width = self.window.cols.len().max(1);
        for (row, ws) in self.window.rows.clone().zip(self.weights.chunks_exact(width)) {
            let first = row * self.window.width + self.window.cols.start;
            all[first..first + ws.len()].copy_from_slice(ws);
        }
        all
    }

    /// The whole frame as the network sees it: the background, plus the box's `values` (as
    /// [`Region::weighted`] gives them).
    fn seen(&self, values: &[f32], background: &[f32]) -> Vec<f32> {
        let mut all = background.to_vec();
        let width = self.window.cols.len().max(1);
        for (row, vs) in self.window.rows.clone().zip(values.chunks_exact(width)) {
            let first = row * self.window.width + self.window.cols.start;
            all[first..first + vs.len()].iter_mut().zip(vs).for_each(|(b, v)| *b += v);
        }
        all
    }

    /// Each box input's `weight · (x − background)`, row by row: the frame seen through the
    /// region, less the background.
    fn weighted(&self, frame: &[f32], background: &[f32]) -> Vec<f32> {
        let width = self.window.cols.len().max(1);
        let mut out = Vec::with_capacity(self.weights.len());
        for (row, ms) in self.window.rows.clone().zip(self.weights.chunks_exact(width)) {
            let first = row * self.window.width + self.window.cols.start;
            let (xs, bs) = (&frame[first..first + width], &background[first..first + width]);
            out.extend(ms.iter().zip(xs).zip(bs).map(|((&m, &x), &b)| m * (x - b)));
        }
        out
    }
}

impl Saliency {
    pub fn validate(&self) -> Result<(), ModelError> {
        let ok = self.radius > 0.0 && self.max_radius >= self.radius && self.growth >= 0.0 && (0.0..=1.0).contains(&self.core);
        if ok && [self.radius, self.max_radius, self.growth, self.lost_peak].iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(ModelError::Inconsistent("saliency radii must be finite with 0 < radius <= max_radius and core in 0..=1"))
        }
    }

    /// Each input's weight: 1 in the core, falling to 0 at the radius; all 1 when there is no
    /// track yet.
    pub fn mask(&self, shape: Shape, track: Option<&Track>) -> Vec<f32> {
        let Some(t) = track else { return vec![1.0; shape.len()] };
        self.circle(shape, t).scatter(shape.len())
    }

    /// The circle's bounding box (clipped to the frame) and the weights inside it: outside the
    /// box every weight is 0 (a side is given up with [`Region::avoiding`]).
    pub fn circle(&self, shape: Shape, t: &Track) -> Region {
        let core = self.core * t.radius;
        let (core2, radius2) = (core * core, t.radius * t.radius);
        let span = |centre: f32, len: usize| {
            let lo = ((centre - t.radius).floor().max(0.0) as usize).min(len);
            let hi = ((centre + t.radius).ceil().max(-1.0) + 1.0).min(len as f32) as usize;
            lo..hi.max(lo)
        };
        let window = Window { width: shape.cols(), rows: span(t.y, shape.rows()), cols: span(t.x, shape.cols()) };
        let mut weights = Vec::with_capacity(window.len());
        for row in window.rows.clone() {
            let dy2 = (row as f32 - t.y).powi(2);
            for col in window.cols.clone() {
                // Squared distances first: only the thin ring between core and radius needs a root.
                let d2 = (col as f32 - t.x).powi(2) + dy2;
                weights.push(if d2 <= core2 {
                    1.0
                } else if d2 >= radius2 {
                    0.0
                } else {
                    0.5 * (1.0 + (std::f32::consts::PI * (d2.sqrt() - core) / (t.radius - core)).cos())
                });
            }
        }
        Region { window, weights }
    }

    /// The weaker axis's strongest unit of a Gaussian readout's outputs (0 when there are none).
    pub fn weakest_peak(units: &[f32], axes: &[Axis]) -> f32 {
        let mut offset = 0;
        let mut weakest = f32::INFINITY;
        for axis in axes {
            let top = units.get(offset..offset + axis.units).map_or(0.0, |u| u.iter().copied().fold(0.0, f32::max));
            weakest = weakest.min(top);
            offset += axis.units;
        }
        if weakest.is_finite() {
            weakest
        } else {
            0.0
        }
    }

    /// Whether an output whose weakest peak is `peak` shows a target.
    pub fn sees(&self, peak: f32) -> bool {
        peak >= self.lost_peak
    }

    /// The track after a new estimate `(x, y)` whose weakest output peak is `peak`.
    pub fn next_track(&self, previous: Option<&Track>, x: f32, y: f32, peak: f32) -> Track {
        match previous {
            Some(p) if !self.sees(peak) => Track { x: p.x, y: p.y, radius: (p.radius + self.growth).min(self.max_radius) },
            _ => Track { x, y, radius: self.radius },
        }
    }
}

/// One target: its network (a two-axis position readout), its salient region, and the
/// calibration of its fit error on clean frames (the fault score). The saliency role is one
/// target; a pair ([`super::Pair`]) is two.
#[derive(Clone, Debug, PartialEq)]
pub struct Target {
    task: TaskNet,
    saliency: Saliency,
    calibration: Option<Calibration>,
}

/// What a saliency stream carries to its next frame: where the target was last seen (`None`
/// before the first frame: the whole frame is seen).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SaliencyState {
    pub track: Option<Track>,
}

/// A track a stream may steer its next region by: finite, with a positive radius.
pub(super) fn check_track(t: &Track) -> Result<(), StateError> {
    if ![t.x, t.y, t.radius].iter().all(|v| v.is_finite()) {
        return Err(StateError::NotFinite("a track"));
    }
    if t.radius <= 0.0 {
        return Err(StateError::Radius);
    }
    Ok(())
}

impl Target {
    pub fn new(task: TaskNet, saliency: Saliency, calibration: Option<Calibration>) -> Result<Self, ModelError> {
        task.check()?;
        saliency.validate()?;
        if !matches!(&task.readout, Readout::Gaussian { axes } if axes.len() == 2) {
            return Err(ModelError::Inconsistent("the saliency roles need a task network with x and y axes"));
        }
        Ok(Target { task, saliency, calibration })
    }

    pub fn task(&self) -> &TaskNet {
        &self.task
    }

    pub fn saliency(&self) -> &Saliency {
        &self.saliency
    }

    pub fn calibration(&self) -> Option<&Calibration> {
        self.calibration.as_ref()
    }

    pub(super) fn check_inputs(&self, n: usize) -> Result<(), ModelError> {
        self.task.check_inputs(n)
    }

    pub(super) fn check_state(&self, state: &SaliencyState) -> Result<(), StateError> {
        state.track.as_ref().map_or(Ok(()), check_track)
    }

    /// A-priori saliency around the last position; with no track yet the whole frame is seen.
    /// Returns the report and where the track is after the frame.
    pub(super) fn step(&self, input: &Input, track: Option<&Track>, frame: &[f32]) -> (Report, Option<Track>) {
        let region = track.map(|t| self.saliency.circle(input.shape(), t));
        self.step_through(input, track, frame, region)
    }

    /// [`Target::step`] through a region already made for `track` (`None` without a track).
    pub(super) fn step_through(
        &self,
        input: &Input,
        track: Option<&Track>,
        frame: &[f32],
        region: Option<Region>,
    ) -> (Report, Option<Track>) {
        let (Some(track), Some(region)) = (track, region) else { return self.whole_frame(input, frame) };
        let background = input.background();
        let values = region.weighted(frame, background);
        let filtered = region.seen(&values, background);
        let units = self.run_window(background, &region, &values).unwrap_or_else(|| self.task.run(&filtered).0);
        let output = self.task.read(units);
        let (fit_error, estimate) = self.position(&output);
        let difference: Vec<f32> = frame.iter().zip(&filtered).map(|(x, f)| (x - f).abs()).collect();
        let next = estimate.map(|(x, y, peak)| self.saliency.next_track(Some(track), x, y, peak)).or(Some(*track));
        let report = Report {
            output,
            expectation: Some(region.scatter(frame.len())),
            difference: Some(difference),
            filtered: Some(filtered),
            fault_score: self.calibrated(fit_error),
            statistic: None,
        };
        (report, next)
    }

    /// The fit error (worse axis) and the estimate with its weaker axis's output peak.
    pub(super) fn position(&self, output: &TaskOutput) -> (Option<f32>, Option<(f32, f32, f32)>) {
        match (output, &self.task.readout) {
            (TaskOutput::Position { values, units, .. }, Readout::Gaussian { axes }) if values.len() == 2 => {
                (output.worst_fit_error(), Some((values[0], values[1], Saliency::weakest_peak(units, axes))))
            }
            _ => (None, None),
        }
    }

    /// The calibrated fit error: 0 without a calibration or a fit.
    fn calibrated(&self, fit_error: Option<f32>) -> f32 {
        match (&self.calibration, fit_error) {
            (Some(c), Some(e)) => c.score(e),
            _ => 0.0,
        }
    }

    /// The task network's output units for an input that is the background outside `region`'s
    /// box and `background + values` inside it: the first layer over the box only (about 19×19
    /// of 48×48 inputs at the hand's radius), starting from its pre-activation for the
    /// background. That is the bias when the background is 0, as it is for every a-priori model
    /// so far (no motion); another background costs one whole-input pass for it. `None` when the
    /// box does not fit the network (the caller runs the whole frame instead).
    fn run_window(&self, background: &[f32], region: &Region, values: &[f32]) -> Option<Vec<f32>> {
        let mut layers = self.task.net.layers().iter();
        let first = layers.next()?;
        let start = if all_zero(background) { first.bias().to_vec() } else { first.pre_activation(background) };
        let hidden = first.forward_window(start, &region.window, values)?;
        Some(layers.fold(hidden, |a, layer| layer.forward_vec(&a)))
    }

    /// No track yet: the whole frame, untouched (`b + (x − b)`, as a mask of ones gives it); the
    /// estimate starts the track.
    fn whole_frame(&self, input: &Input, frame: &[f32]) -> (Report, Option<Track>) {
        let filtered: Vec<f32> = frame.iter().zip(input.background()).map(|(&x, &b)| b + (x - b)).collect();
        let difference: Vec<f32> = frame.iter().zip(&filtered).map(|(x, f)| (x - f).abs()).collect();
        let (units, _) = self.task.run(&filtered);
        let output = self.task.read(units);
        let (fit_error, estimate) = self.position(&output);
        let next = estimate.map(|(x, y, peak)| self.saliency.next_track(None, x, y, peak));
        let report = Report {
            output,
            expectation: None,
            difference: Some(difference),
            filtered: Some(filtered),
            fault_score: self.calibrated(fit_error),
            statistic: None,
        };
        (report, next)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The weight rule written plainly over every pixel.
    fn naive(s: &Saliency, shape: Shape, t: &Track) -> Vec<f32> {
        let core = s.core * t.radius;
        (0..shape.len())
            .map(|i| {
                let d = ((i % shape.cols()) as f32 - t.x).hypot((i / shape.cols()) as f32 - t.y);
                if d <= core {
                    1.0
                } else if d >= t.radius {
                    0.0
                } else {
                    0.5 * (1.0 + (std::f32::consts::PI * (d - core) / (t.radius - core)).cos())
                }
            })
            .collect()
    }

    /// A 48×48 → 24 tanh → 2 × 48 logistic target, random weights, and its input.
    fn target(background: Vec<f32>) -> (Target, Input) {
        use crate::filter::InputRange;
        use crate::net::{Activation, Network};
        let axis = |name: &str| Axis { name: name.into(), units: 48, pixels: 48 };
        let net = Network::random(48 * 48, &[(24, Activation::Tanh), (96, Activation::Logistic)], 3);
        let task = TaskNet { net, hidden_layers: 1, readout: Readout::Gaussian { axes: vec![axis("x"), axis("y")] } };
        let saliency = Saliency { radius: 9.0, max_radius: 24.0, growth: 3.0, lost_peak: 0.0, core: 0.4 };
        let input = Input::new(Shape::new(48, 48).expect("shape"), InputRange::UNIT, background).expect("input");
        (Target::new(task, saliency, None).expect("valid"), input)
    }

    #[test]
    fn the_box_only_pass_gives_the_whole_frame_forward() {
        let frame: Vec<f32> = (0..48 * 48).map(|i| ((i * 37 % 101) as f32 / 101.0) * 0.5).collect();
        for background in [vec![0.0; 48 * 48], (0..48 * 48).map(|i| (i as f32 * 0.3).sin() * 0.1).collect()] {
            let (target, input) = target(background);
            let (s, shape, background) = (target.saliency(), input.shape(), input.background());
            for (x, y, radius) in [(20.3, 17.8, 9.0), (0.0, 0.0, 9.0), (47.0, 47.0, 24.0), (-5.0, 60.0, 9.0), (24.5, 24.5, 0.5)] {
                let t = Track { x, y, radius };
                let region = s.circle(shape, &t);
                let values = region.weighted(&frame, background);
                let fast = target.run_window(background, &region, &values).expect("the box fits");
                // The plain rule: every input through the mask, the whole network.
                let mask = s.mask(shape, Some(&t));
                let filtered: Vec<f32> = frame.iter().zip(background).zip(&mask).map(|((&x, &b), &m)| b + m * (x - b)).collect();
                assert_eq!(region.seen(&values, background), filtered);
                let (units, _) = target.task.run(&filtered);
                for (a, b) in fast.iter().zip(&units) {
                    assert!((a - b).abs() < 1e-5, "track ({x}, {y}, r {radius}): {a} vs {b}");
                }
            }
        }
    }

    #[test]
    fn bounding_box_mask_matches_the_plain_rule_everywhere() {
        let s = Saliency { radius: 9.0, max_radius: 24.0, growth: 3.0, lost_peak: 0.1, core: 0.4 };
        let shape = Shape::new(48, 48).expect("shape");
        for (x, y, radius) in
            [(20.3, 17.8, 9.0), (0.0, 0.0, 9.0), (47.0, 47.0, 24.0), (-5.0, 60.0, 9.0), (100.0, 3.0, 9.0), (24.5, 24.5, 0.5)]
        {
            let t = Track { x, y, radius };
            let fast = s.mask(shape, Some(&t));
            for (i, (a, b)) in fast.iter().zip(naive(&s, shape, &t)).enumerate() {
                assert!((a - b).abs() < 1e-5, "track ({x}, {y}, r {radius}) pixel {i}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn avoiding_gives_up_the_other_side_of_the_bisector() {
        let t = Track { x: 10.0, y: 20.0, radius: 9.0 };
        let hard = Avoid { x: 20.0, y: 20.0, edge: 0.0 };
        // The bisector is the column x = 15.
        assert_eq!(hard.weight(&t, 14.9, 3.0), 1.0);
        assert_eq!(hard.weight(&t, 15.1, 40.0), 0.0);
        assert_eq!(hard.weight(&t, 15.0, 20.0), 0.5);
        let soft = Avoid { edge: 1.0, ..hard };
        assert_eq!(soft.weight(&t, 14.5, 20.0), 1.0);
        assert_eq!(soft.weight(&t, 15.5, 20.0), 0.0);
        assert!((soft.weight(&t, 14.75, 0.0) - 0.75).abs() < 1e-6, "a linear ramp across the bisector");
        // A diagonal pair: the side is decided by distance, not by a coordinate.
        let diag = Avoid { x: 16.0, y: 26.0, edge: 0.0 };
        for (col, row) in [(13.0, 22.0), (12.0, 30.0), (19.0, 14.0), (17.0, 25.0), (8.0, 27.0)] {
            let nearer_own = (col - t.x).hypot(row - t.y) < (col - diag.x).hypot(row - diag.y);
            assert_eq!(diag.weight(&t, col, row), if nearer_own { 1.0 } else { 0.0 }, "({col}, {row})");
        }
        let same = Avoid { x: t.x, y: t.y, edge: 1.0 };
        assert_eq!(same.weight(&t, 0.0, 0.0), 1.0, "no side to give up when the tracks coincide");
    }

    #[test]
    fn an_avoiding_region_is_the_circle_times_the_split() {
        let s = Saliency { radius: 9.0, max_radius: 24.0, growth: 3.0, lost_peak: 0.1, core: 0.4 };
        let shape = Shape::new(48, 48).expect("shape");
        for (t, other) in [
            (Track { x: 20.3, y: 17.8, radius: 9.0 }, (27.0, 21.0)),
            (Track { x: 2.0, y: 45.0, radius: 12.0 }, (8.0, 40.0)),
            (Track { x: 24.0, y: 24.0, radius: 9.0 }, (24.0, 24.0)),
        ] {
            let a = Avoid { x: other.0, y: other.1, edge: 1.0 };
            let plain = naive(&s, shape, &t);
            let split = s.circle(shape, &t).avoiding(&t, &a).scatter(shape.len());
            for (i, (&w, &p)) in split.iter().zip(&plain).enumerate() {
                let (col, row) = ((i % 48) as f32, (i / 48) as f32);
                assert!((w - p * a.weight(&t, col, row)).abs() < 1e-5, "pixel ({col}, {row}): {w} vs {p}");
                let margin = (col - a.x).hypot(row - a.y) - (col - t.x).hypot(row - t.y);
                if margin < -1.0 {
                    assert_eq!(w, 0.0, "pixel ({col}, {row}) is well on the other track's side");
                }
            }
        }
    }

    #[test]
    fn the_other_hands_blob_is_not_seen_while_its_track_is_on_it() {
        let (target, input) = target(vec![0.0; 48 * 48]);
        // Two blobs 8 px apart: within one plain circle.
        let frame: Vec<f32> = (0..48 * 48)
            .map(|i| {
                let (col, row) = ((i % 48) as f32, (i / 48) as f32);
                let blob = |x: f32, y: f32| if (col - x).hypot(row - y) <= 3.0 { 0.8 } else { 0.0 };
                blob(20.0, 20.0) + blob(28.0, 20.0)
            })
            .collect();
        let t = Track { x: 20.0, y: 20.0, radius: 9.0 };
        let seen = |avoid: Option<&Avoid>| {
            let (s, shape) = (target.saliency(), input.shape());
            let region = avoid.map_or_else(|| s.circle(shape, &t), |a| s.circle(shape, &t).avoiding(&t, a));
            let (report, _) = target.step_through(&input, Some(&t), &frame, Some(region));
            report.filtered.expect("saliency filters")
        };
        let (plain, avoiding) = (seen(None), seen(Some(&Avoid { x: 28.0, y: 20.0, edge: 1.0 })));
        assert!(plain[20 * 48 + 26] > 0.0, "the plain circle reaches the other blob");
        assert!((25..=31).all(|col| avoiding[20 * 48 + col] == 0.0), "the other blob is the background");
        assert_eq!(avoiding[20 * 48 + 20], 0.8, "the own blob is untouched");
    }
}
