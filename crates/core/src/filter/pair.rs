//! Two targets tracked at once, each by its own network: the joint a-priori expectation "each
//! target is near where *it* was". Three rules on top of each target's salient circle:
//!
//! - each circle gives up the side of the frame nearer the other target's track (`Avoid`),
//!   unless the two tracks are on one blob (then one of them is wrong, and splitting the blob
//!   would push the right one off);
//! - re-acquisition by exclusion: each target also searches the whole frame with the other
//!   target's circle moved to the background (the other target is gone, so its network sees only
//!   its own target besides clutter), and its track jumps to a well-fitted find that is stronger
//!   than what its circle showed and stays in one place for a few frames;
//! - two tracks that stay crossed (the partner, normally the one at smaller x, lying well to the
//!   first target's right) for long, or deeply, have swapped targets, and are exchanged;
//! - when one of two tracks that shared a blob jumps to a find, the find goes to the track on
//!   whose side it lies (the partner's being the smaller x).
//!
//! Both regions and both searches are drawn from the tracks before the frame, so neither target
//! goes first. Measured in BENCHMARKS.md, `## Hand`.

use super::saliency::check_track;
use super::task::{Report, TaskOutput};
use super::{Avoid, Input, ModelError, Region, StateError, Target, Track};

/// Two saliency targets and the rules that join them. The first target's answer is the step's
/// output; the partner's is reported beside it.
#[derive(Clone, Debug, PartialEq)]
pub struct Pair {
    first: Target,
    partner: Target,
    /// The name the partner was trained under (a model file holds it).
    partner_name: String,
    rule: PairRule,
}

/// The rules that join two tracks (pixels and frames).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairRule {
    /// Width of the ramp across the bisector between the two tracks (0: a hard split).
    pub edge: f32,
    /// Tracks closer than this are on one blob: both see their plain circles. Also how near two
    /// exclusion finds must be to count as the same place.
    pub same_blob: f32,
    /// An exclusion find counts only below this fit error (worse axis)...
    pub exclusion_fit: f32,
    /// ...more than this far from the track's own output and from the other track...
    pub apart: f32,
    /// ...found at the same place on this many frames in a row.
    pub exclusion_frames: u32,
    /// When two crossed tracks are exchanged.
    pub exchange: Exchange,
    /// A jump from tracks closer than this before the frame (one blob for both, as far as the
    /// tracks tell) leaves the two in side order: the find and the other track are exchanged when
    /// they are crossed (0: never).
    pub shared: f32,
}

/// When two crossed tracks (the partner's right of the first target's) count as swapped, and are
/// exchanged.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Exchange {
    /// The partner's track more than `by` right of the first target's for `frames` frames in a row
    /// (0: never). Model file version 5.
    Frames { by: f32, frames: u32 },
    /// The depth of the crossing beyond `margin`, summed (in whole pixels) over the frames since
    /// the tracks were last in order, reaches `depth` pixel-frames (0: never): deep crossings are
    /// exchanged sooner than shallow ones, which still wait. An exclusion jump that leaves the
    /// tracks crossed adds `jump` (the find lies on the other track's side: a sign of a swap).
    Depth { margin: f32, depth: u32, jump: u32 },
}

impl Exchange {
    /// The crossing count after a frame whose tracks (before it) are `first` and `partner`:
    /// frames in a row, or summed depth.
    fn count(&self, previous: u32, first: Option<Track>, partner: Option<Track>) -> u32 {
        let Some(crossed_by) = first.zip(partner).map(|(f, p)| p.x - f.x) else { return 0 };
        match *self {
            Exchange::Frames { by, .. } if crossed_by > by => previous.saturating_add(1),
            Exchange::Depth { margin, .. } if crossed_by > 0.0 => {
                previous.saturating_add((crossed_by - margin).max(0.0).round() as u32)
            }
            _ => 0,
        }
    }

    /// The crossing count after an exclusion jump that left the tracks crossed.
    fn jumped_across(&self, count: u32) -> u32 {
        match *self {
            Exchange::Frames { .. } => count,
            Exchange::Depth { jump, .. } => count.saturating_add(jump),
        }
    }

    /// Whether a crossing count means the tracks have swapped.
    fn swapped(&self, count: u32) -> bool {
        match *self {
            Exchange::Frames { frames, .. } => frames > 0 && count >= frames,
            Exchange::Depth { depth, .. } => depth > 0 && count >= depth,
        }
    }
}

/// What a pair stream carries to its next frame: both tracks and the rules' counters.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PairState {
    pub first: Option<Track>,
    pub partner: Option<Track>,
    /// Each target's pending exclusion find: first, partner.
    pub candidates: [Option<Candidate>; 2],
    /// How long (or, with [`Exchange::Depth`], how deeply) the two tracks have been crossed.
    pub crossed: u32,
}

/// Where an exclusion search found a blob, and on how many frames in a row.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    pub x: f32,
    pub y: f32,
    pub frames: u32,
}

/// What a pair step reports besides the first target's answer (the step's output).
#[derive(Clone, Debug, PartialEq)]
pub struct PairOutput {
    /// Where the first target's track is after the frame.
    pub track: Option<Track>,
    pub partner: PartnerResult,
}

/// The partner's answer for one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct PartnerResult {
    pub output: TaskOutput,
    /// Where the partner's track is after the frame.
    pub track: Option<Track>,
}

/// A network's estimate over a whole frame: position, weaker axis's output peak, worse axis's
/// fit error.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sighting {
    pub x: f32,
    pub y: f32,
    pub peak: f32,
    pub fit_error: f32,
}

impl PairRule {
    pub fn validate(&self) -> Result<(), ModelError> {
        let crossing = match self.exchange {
            Exchange::Frames { by, .. } => by,
            Exchange::Depth { margin, .. } => margin,
        };
        let lengths = [self.edge, self.same_blob, self.exclusion_fit, self.apart, crossing, self.shared];
        if lengths.iter().all(|v| v.is_finite() && *v >= 0.0) && self.exclusion_frames > 0 {
            Ok(())
        } else {
            Err(ModelError::Inconsistent("pair rule lengths must be finite and non-negative, and exclusion frames positive"))
        }
    }

    /// The crossing count after a frame whose tracks (before it) are `first` and `partner`.
    pub fn crossing(&self, previous: u32, first: Option<Track>, partner: Option<Track>) -> u32 {
        self.exchange.count(previous, first, partner)
    }

    /// Whether two tracks closer than `shared` before the frame are on one blob for this rule.
    fn shared_blob(&self, tracks: [Option<Track>; 2]) -> bool {
        matches!(tracks, [Some(a), Some(b)] if (a.x - b.x).hypot(a.y - b.y) < self.shared)
    }

    /// What each of two tracks' regions gives up: the other's side, unless they are on one blob.
    fn avoidances(&self, tracks: [Option<Track>; 2]) -> [Option<Avoid>; 2] {
        match tracks {
            [Some(a), Some(b)] if (a.x - b.x).hypot(a.y - b.y) >= self.same_blob => {
                let avoid = |t: Track| Some(Avoid { x: t.x, y: t.y, edge: self.edge });
                [avoid(b), avoid(a)]
            }
            _ => [None, None],
        }
    }
}

impl Pair {
    pub fn new(first: Target, partner: Target, partner_name: impl Into<String>, rule: PairRule) -> Result<Self, ModelError> {
        rule.validate()?;
        Ok(Pair { first, partner, partner_name: partner_name.into(), rule })
    }

    pub fn first(&self) -> &Target {
        &self.first
    }

    pub fn partner(&self) -> &Target {
        &self.partner
    }

    pub fn partner_name(&self) -> &str {
        &self.partner_name
    }

    pub fn rule(&self) -> &PairRule {
        &self.rule
    }

    pub(super) fn check_inputs(&self, n: usize) -> Result<(), ModelError> {
        self.first.check_inputs(n)?;
        self.partner.check_inputs(n)
    }

    pub(super) fn check_state(&self, state: &PairState) -> Result<(), StateError> {
        for t in state.first.iter().chain(&state.partner) {
            check_track(t)?;
        }
        if !state.candidates.iter().flatten().all(|c| c.x.is_finite() && c.y.is_finite()) {
            return Err(StateError::NotFinite("a pending exclusion find"));
        }
        Ok(())
    }
}

/// What `target` finds in the whole `frame` once `other`'s plain circle (at the target's base
/// radius) is moved to the background. `None` without a fit.
pub fn exclusion_search(target: &Target, input: &Input, frame: &[f32], other: &Track) -> Option<Sighting> {
    let saliency = target.saliency();
    excluding(target, input.background(), frame, &saliency.circle(input.shape(), &Track { radius: saliency.radius, ..*other }))
}

/// What `target` finds in the whole `frame` once `circle` is moved to the background.
fn excluding(target: &Target, background: &[f32], frame: &[f32], circle: &Region) -> Option<Sighting> {
    // Only the circle's bounding box changes.
    let (window, width) = (&circle.window, circle.window.cols.len());
    let mut excluded = frame.to_vec();
    if width > 0 {
        for (row, weights) in window.rows.clone().zip(circle.weights.chunks_exact(width)) {
            let first = row * window.width + window.cols.start;
            let (xs, bs) = (&mut excluded[first..first + width], &background[first..first + width]);
            xs.iter_mut().zip(bs).zip(weights).for_each(|((x, &b), &m)| *x += m * (b - *x));
        }
    }
    let output = target.task().read(target.task().run(&excluded).0);
    match target.position(&output) {
        (Some(fit_error), Some((x, y, peak))) => Some(Sighting { x, y, peak, fit_error }),
        _ => None,
    }
}

impl Pair {
    /// One frame: both targets stepped through their regions, then each track's exclusion
    /// search. The report is the first target's, widened to the partner's region (the mask the
    /// larger of the two regions' weights per input) and with the larger of the two fault scores.
    pub(super) fn step(&self, input: &Input, state: &PairState, frame: &[f32]) -> (Report, PairOutput, PairState) {
        let rule = &self.rule;
        let mut before = [state.first, state.partner];
        let mut candidates = state.candidates;
        let mut crossed = rule.crossing(state.crossed, before[0], before[1]);
        if rule.exchange.swapped(crossed) {
            before.swap(0, 1);
            candidates = [None, None];
            crossed = 0;
        }
        let shared = rule.shared_blob(before);
        let avoid = rule.avoidances(before);
        let targets = [&self.first, &self.partner];
        // Each track's plain circle serves its own region (before the split) and, when the
        // radius and core agree, the other target's exclusion search: built once.
        let circles = [0, 1].map(|j| before[j].map(|t| targets[j].saliency().circle(input.shape(), &t)));
        let mut tracks = [None; 2];
        let mut jumped = false;
        // One target's step and search; the first target's runs first so that, on a new stream,
        // the partner can start away from the first's new track.
        let mut step_target = |k: usize| {
            let (target, region) = (targets[k], targets[k].saliency());
            let seen = match (&circles[k], before[k], avoid[k]) {
                (Some(c), Some(t), Some(a)) => Some(c.clone().avoiding(&t, &a)),
                (c, _, _) => c.clone(),
            };
            let (report, next) = target.step_through(input, before[k].as_ref(), frame, seen);
            tracks[k] = next;
            let exclusion = |other: &Track| match &circles[1 - k] {
                Some(c)
                    if before[1 - k] == Some(*other)
                        && other.radius == region.radius
                        && targets[1 - k].saliency().core == region.core =>
                {
                    excluding(target, input.background(), frame, c)
                }
                _ => exclusion_search(target, input, frame, other),
            };
            if before[k].is_none() {
                // A new stream: the target with no track yet starts where its network finds it
                // with the other target's circle moved to the background, so the two do not
                // start on one blob.
                if let Some(other) = before[1 - k].or(tracks[1 - k]) {
                    if let Some(f) = exclusion(&other) {
                        tracks[k] = Some(Track { x: f.x, y: f.y, radius: region.radius });
                    }
                }
            } else if let (Some(other), Some(local)) = (before[1 - k], target.position(&report.output).1) {
                let found = exclusion(&other).filter(|f| {
                    let apart = |x: f32, y: f32| (f.x - x).hypot(f.y - y) > rule.apart;
                    f.fit_error < rule.exclusion_fit && f.peak > local.2 && apart(local.0, local.1) && apart(other.x, other.y)
                });
                candidates[k] = found.map(|f| match candidates[k] {
                    Some(c) if (f.x - c.x).hypot(f.y - c.y) < rule.same_blob => {
                        Candidate { x: f.x, y: f.y, frames: c.frames + 1 }
                    }
                    _ => Candidate { x: f.x, y: f.y, frames: 1 },
                });
                if let Some(c) = candidates[k].filter(|c| c.frames >= rule.exclusion_frames) {
                    candidates[k] = None;
                    jumped = true;
                    tracks[k] = Some(Track { x: c.x, y: c.y, radius: region.radius });
                }
            }
            report
        };
        let mut first = step_target(0);
        let partner = step_target(1);
        if let [Some(f), Some(p)] = tracks {
            if jumped && p.x > f.x {
                if shared {
                    // Two tracks on one blob cannot tell which of them the find belongs to: the
                    // body prior can.
                    tracks.swap(0, 1);
                    candidates = [None, None];
                } else {
                    crossed = rule.exchange.jumped_across(crossed);
                }
            }
        }
        merge_regions(&mut first, &partner, frame, input.background());
        first.fault_score = first.fault_score.max(partner.fault_score);
        let output = PairOutput { track: tracks[0], partner: PartnerResult { output: partner.output, track: tracks[1] } };
        (first, output, PairState { first: tracks[0], partner: tracks[1], candidates, crossed })
    }
}

/// The first target's reported mask, filtered frame and difference, widened to what either
/// region kept: the mask the larger weight per input.
fn merge_regions(first: &mut Report, partner: &Report, frame: &[f32], background: &[f32]) {
    let (Some(mask), Some(other)) = (first.expectation.as_mut(), partner.expectation.as_ref()) else { return };
    mask.iter_mut().zip(other).for_each(|(m, &o)| *m = m.max(o));
    let filtered: Vec<f32> = frame.iter().zip(background).zip(mask.iter()).map(|((&x, &b), &m)| b + m * (x - b)).collect();
    first.difference = Some(frame.iter().zip(&filtered).map(|(x, f)| (x - f).abs()).collect());
    first.filtered = Some(filtered);
}

#[cfg(test)]
mod tests {
    use super::*;

    const RULE: PairRule = PairRule {
        edge: 1.0,
        same_blob: 4.0,
        exclusion_fit: 0.1,
        apart: 6.0,
        exclusion_frames: 2,
        exchange: Exchange::Depth { margin: 8.0, depth: 200, jump: 100 },
        shared: 6.0,
    };

    #[test]
    fn each_region_gives_up_the_other_side_only_when_the_tracks_are_apart() {
        let t = |x, y| Some(Track { x, y, radius: 9.0 });
        let [a, b] = RULE.avoidances([t(10.0, 20.0), t(24.0, 20.0)]);
        assert_eq!((a.map(|a| (a.x, a.y)), b.map(|b| (b.x, b.y))), (Some((24.0, 20.0)), Some((10.0, 20.0))));
        assert_eq!(RULE.avoidances([t(10.0, 20.0), t(10.0 + 0.9 * RULE.same_blob, 20.0)]), [None, None], "one blob");
        assert_eq!(RULE.avoidances([t(10.0, 20.0), None]), [None, None]);
    }

    #[test]
    fn a_rule_with_a_negative_length_or_no_exclusion_frames_is_refused() {
        assert!(RULE.validate().is_ok());
        assert!(PairRule { apart: -1.0, ..RULE }.validate().is_err());
        assert!(PairRule { same_blob: f32::NAN, ..RULE }.validate().is_err());
        assert!(PairRule { exclusion_frames: 0, ..RULE }.validate().is_err());
        assert!(PairRule { shared: -1.0, ..RULE }.validate().is_err());
        assert!(PairRule { exchange: Exchange::Frames { by: f32::INFINITY, frames: 20 }, ..RULE }.validate().is_err());
    }

    #[test]
    fn a_crossing_counts_frames_beyond_its_depth_or_its_summed_depth_until_the_tracks_are_in_order() {
        let t = |x| Some(Track { x, y: 20.0, radius: 9.0 });
        let frames = Exchange::Frames { by: 12.0, frames: 20 };
        assert_eq!(frames.count(7, t(10.0), t(22.5)), 8);
        assert_eq!(frames.count(7, t(10.0), t(21.5)), 0, "a shallow crossing restarts the count");
        let depth = Exchange::Depth { margin: 8.0, depth: 200, jump: 100 };
        assert_eq!(depth.count(7, t(10.0), t(30.0)), 19, "12 px beyond the margin");
        assert_eq!(depth.count(7, t(10.0), t(15.0)), 7, "crossed within the margin: held");
        assert_eq!(depth.count(7, t(10.0), t(9.0)), 0, "in order again");
        assert_eq!(depth.count(7, None, t(30.0)), 0);
        assert!(depth.swapped(200) && !depth.swapped(199));
        assert!(!Exchange::Depth { margin: 8.0, depth: 0, jump: 100 }.swapped(1000), "0 never exchanges");
        assert_eq!((depth.jumped_across(7), frames.jumped_across(7)), (107, 7), "a jump across counts half an exchange");
        assert!(frames.swapped(20) && !frames.swapped(19));
        assert_eq!(depth.count(u32::MAX, t(10.0), t(30.0)), u32::MAX, "a restored count cannot overflow");
    }

    #[test]
    fn tracks_share_a_blob_only_when_closer_than_the_rule_says() {
        let t = |x| Some(Track { x, y: 20.0, radius: 9.0 });
        assert!(RULE.shared_blob([t(10.0), t(15.0)]));
        assert!(!RULE.shared_blob([t(10.0), t(17.0)]));
        assert!(!RULE.shared_blob([t(10.0), None]));
        assert!(!PairRule { shared: 0.0, ..RULE }.shared_blob([t(10.0), t(10.0)]), "0 never");
    }
}
