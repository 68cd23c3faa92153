//! From a per-frame statistic to a fault score in [0, 1]: against the statistic's values on
//! fault-free validation frames ([`Calibration`]), or against a fitted distribution that each
//! stream keeps following ([`Tracking`]).

use super::ModelError;

/// Turns a per-frame statistic (e.g. the mean difference) into a fault score in [0, 1]: the
/// share of fault-free validation frames whose statistic was lower. So on fault-free data
/// `fault_score > 1 − a` alarms on about a fraction `a` of frames, whatever the statistic's units.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    sorted: Vec<f32>,
}

impl Calibration {
    /// From the statistic on fault-free frames; non-finite values are dropped. `None` when no
    /// finite value remains.
    pub fn from_normal(values: impl IntoIterator<Item = f32>) -> Option<Self> {
        let mut sorted: Vec<f32> = values.into_iter().filter(|v| v.is_finite()).collect();
        if sorted.is_empty() {
            return None;
        }
        sorted.sort_by(f32::total_cmp);
        Some(Calibration { sorted })
    }

    pub fn values(&self) -> &[f32] {
        &self.sorted
    }

    pub fn score(&self, statistic: f32) -> f32 {
        if statistic.is_nan() {
            return 1.0;
        }
        self.sorted.partition_point(|&v| v < statistic) as f32 / self.sorted.len() as f32
    }

    /// The statistic above which a fraction `false_alarm_rate` of normal frames lie.
    pub fn threshold(&self, false_alarm_rate: f32) -> f32 {
        let q = (1.0 - false_alarm_rate.clamp(0.0, 1.0)) * (self.sorted.len() - 1) as f32;
        self.sorted[(q.round() as usize).min(self.sorted.len() - 1)]
    }
}

/// Below this tail probability [`score_of_tail`] is log-scaled, so that the score never
/// saturates: down to it, `fault_score > 1 − a` flags a share a of normal frames.
pub const LOG_KNEE: f64 = 1e-3;

/// A tracked score's spread never shrinks below this share of the model's own (a flat stream
/// would otherwise make any change infinitely surprising).
pub const MIN_SPREAD_SHARE: f32 = 0.1;

/// The statistic judged against its recent past, the way NAB's best detectors judge their raw
/// scores (HTM's anomaly likelihood): a short exponential mean of the statistic (weight
/// `smoothing` on the newest frame), its logarithm compared with a Gaussian of mean `mean` and
/// spread `spread`, fitted on validation frames; each stream then moves that Gaussian with
/// weight `memory` per frame it judges normal (a fault is not learnt as normal: alarmed frames,
/// even clipped, widened the Gaussian until a long fault hid itself), so that what counts as
/// normal drifts with the stream (a memory of 0 keeps the fitted one). The tail is the fitted
/// Gaussian's, beyond the validation range too, and the score is [`score_of_tail`] of it:
/// continuous, and never saturated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tracking {
    pub mean: f32,
    pub spread: f32,
    pub smoothing: f32,
    pub memory: f32,
}

/// A stream's own part of a [`Tracking`]: the short mean of its statistic and its Gaussian.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tracked {
    pub short: f32,
    pub mean: f32,
    pub spread: f32,
}

impl Tracked {
    pub fn is_valid(&self) -> bool {
        self.short.is_finite() && self.short >= 0.0 && self.mean.is_finite() && self.spread.is_finite() && self.spread > 0.0
    }
}

impl Tracking {
    pub fn new(mean: f32, spread: f32, smoothing: f32, memory: f32) -> Result<Self, ModelError> {
        let ok = mean.is_finite()
            && spread.is_finite()
            && spread > 0.0
            && smoothing > 0.0
            && smoothing <= 1.0
            && (0.0..1.0).contains(&memory);
        if !ok {
            return Err(ModelError::Inconsistent(
                "a tracked score needs a finite mean, a positive spread, smoothing in (0, 1] and memory in [0, 1)",
            ));
        }
        Ok(Tracking { mean, spread, smoothing, memory })
    }

    /// Fitted on the statistic of consecutive fault-free frames (smoothed as a stream smooths
    /// it); `None` without two finite values.
    pub fn fit(statistics: &[f32], smoothing: f32, memory: f32) -> Option<Result<Self, ModelError>> {
        let mut short = None;
        let logs: Vec<f64> = statistics
            .iter()
            .filter(|s| s.is_finite())
            .map(|&s| {
                let m = smoothed(short, s, smoothing);
                short = Some(m);
                log_of(m)
            })
            .collect();
        if logs.len() < 2 {
            return None;
        }
        let n = logs.len() as f64;
        let mean = logs.iter().sum::<f64>() / n;
        let variance = logs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
        // A constant statistic still needs a spread: a hundredth of a natural-log unit.
        let spread = variance.sqrt().max(0.01);
        Some(Tracking::new(mean as f32, spread as f32, smoothing, memory))
    }

    /// The fault score of a frame's `statistic` for a stream in `state` (`None`: its first
    /// judged frame, against the model's own fit), and the stream's state after it: its
    /// Gaussian moves only if the score is below `normal_below`.
    pub fn judge(&self, state: Option<&Tracked>, statistic: f32, normal_below: f32) -> (f32, Tracked) {
        let floor = MIN_SPREAD_SHARE * self.spread;
        let (short, mean, spread) = match state {
            Some(t) => (Some(t.short), t.mean, t.spread.max(floor)),
            None => (None, self.mean, self.spread),
        };
        if !statistic.is_finite() {
            let kept = state.copied().unwrap_or(Tracked { short: 0.0, mean, spread });
            return (1.0, kept);
        }
        let short = smoothed(short, statistic, self.smoothing);
        let x = log_of(short);
        let (mu, sigma) = (f64::from(mean), f64::from(spread));
        let score = score_of_tail(log_gaussian_tail((x - mu) / sigma));
        let lambda = if score < normal_below { f64::from(self.memory) } else { 0.0 };
        let step = x - mu;
        let variance = (1.0 - lambda) * (sigma * sigma + lambda * step * step);
        let next = Tracked { short, mean: (mu + lambda * step) as f32, spread: (variance.sqrt() as f32).max(floor) };
        (score, next)
    }
}

fn smoothed(short: Option<f32>, statistic: f32, smoothing: f32) -> f32 {
    match short {
        Some(s) => s + smoothing * (statistic - s),
        None => statistic,
    }
}

/// The natural log of a non-negative statistic, kept finite at 0.
fn log_of(statistic: f32) -> f64 {
    f64::from(statistic).max(1e-30).ln()
}

/// ln P(Z > z) for a standard Gaussian Z, without underflow however large z is: Numerical
/// Recipes' `erfcc` (fractional error below 1.2e-7 everywhere) is `t·exp(−u² + poly(t))`, so its
/// log is taken term by term.
pub fn log_gaussian_tail(z: f64) -> f64 {
    let u = z.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.5 * u);
    let poly = -1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98 + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let log_erfc = t.ln() - u * u + poly;
    if z >= 0.0 {
        log_erfc + 0.5f64.ln()
    } else {
        (1.0 - 0.5 * log_erfc.exp()).ln()
    }
}

/// A tail probability (as its log) as a fault score: 1 − tail down to [`LOG_KNEE`], then
/// `1 − knee / (1 + decades below the knee)`, continuous and strictly increasing as the tail
/// shrinks, so that far-out frames still rank among themselves.
pub fn score_of_tail(log_tail: f64) -> f32 {
    let knee = LOG_KNEE.ln();
    if log_tail >= knee {
        (1.0 - log_tail.exp()) as f32
    } else {
        (1.0 - LOG_KNEE / (1.0 + (knee - log_tail) / std::f64::consts::LN_10)) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn score_is_the_empirical_tail() {
        let cal = Calibration::from_normal((0..100).map(|i| i as f32)).expect("values");
        assert_eq!(cal.score(-1.0), 0.0);
        assert_eq!(cal.score(50.0), 0.5);
        assert_eq!(cal.score(1e9), 1.0);
        let alarms = (0..100).filter(|&i| cal.score(i as f32 + 0.5) > 0.95).count();
        assert_eq!(alarms, 5, "a threshold of 1 - 0.05 flags 5% of normal frames");
        assert!(Calibration::from_normal([f32::NAN]).is_none());
    }

    #[test]
    fn the_gaussian_tail_is_accurate_and_its_score_never_saturates() {
        for (z, tail) in [(0.0, 0.5), (1.0, 0.158_655_253_931_457), (-2.0, 0.977_249_868_051_821), (3.0, 1.349_898_031_630_09e-3)]
        {
            let got = log_gaussian_tail(z).exp();
            assert!((got - tail).abs() < 2e-7 * tail, "z = {z}: {got} vs {tail}");
        }
        // z = 40: about 3.7e-350, below f64's range, still a finite log.
        assert!((log_gaussian_tail(40.0) - (-804.608)).abs() < 0.01, "{}", log_gaussian_tail(40.0));
        let scores: Vec<f32> =
            [0.0, 2.0, 3.0, 3.09, 5.0, 10.0, 40.0, 200.0].iter().map(|&z| score_of_tail(log_gaussian_tail(z))).collect();
        assert!(scores.windows(2).all(|w| w[0] < w[1]), "increasing and never 1: {scores:?}");
        assert!(scores.iter().all(|s| *s < 1.0));
        // Down to the knee it is 1 − tail, as the false-alarm rule needs.
        assert!((score_of_tail(0.01f64.ln()) - 0.99).abs() < 1e-6);
        assert!((score_of_tail(LOG_KNEE.ln()) - (1.0 - LOG_KNEE as f32)).abs() < 1e-6);
    }

    #[test]
    fn a_tracked_score_alarms_on_its_share_and_follows_a_slow_drift() {
        use rand::Rng;
        let mut rng = crate::net::rng_from_seed(9);
        let normal: Vec<f32> = (0..4000).map(|_| rng.random::<f32>() + 0.5).collect();
        let tracking = Tracking::fit(&normal[..1000], 0.5, 0.01).expect("values").expect("valid");
        let mut state = None;
        let mut flagged = 0;
        for &s in &normal[1000..] {
            let (score, next) = tracking.judge(state.as_ref(), s, 0.99);
            flagged += usize::from(score > 0.95);
            state = Some(next);
        }
        let share = flagged as f32 / 3000.0;
        assert!((0.02..0.09).contains(&share), "{share} of normal frames above 0.95");
        // The statistic doubles, slowly: a stream that tracks follows it, a fixed fit alarms.
        let fixed = Tracking { memory: 0.0, ..tracking };
        let late_alarms = |t: &Tracking| {
            let mut state = None;
            let scores: Vec<f32> = normal
                .iter()
                .enumerate()
                .map(|(i, &s)| {
                    let (score, next) = t.judge(state.as_ref(), s * (1.0 + i as f32 / 4000.0), 0.99);
                    state = Some(next);
                    score
                })
                .collect();
            scores[3000..].iter().filter(|&&s| s > 0.95).count() as f32 / 1000.0
        };
        let (tracked, held) = (late_alarms(&tracking), late_alarms(&fixed));
        assert!(tracked < 0.15 && held > 2.0 * tracked, "alarms late in the drift: {tracked} tracked, {held} fixed");
        // A sudden doubling is alarmed at once.
        let (jump, _) = tracking.judge(state.as_ref(), 2.0 * normal[0].max(1.2), 0.99);
        assert!(jump > 0.99, "{jump}");
        // A flat stream's spread stays above the floor, and a bad state is told apart.
        let flat = Tracking::fit(&[1.0; 50], 1.0, 0.1).expect("values").expect("valid");
        let (_, after) = (0..500).fold((0.0, None), |(_, s): (f32, Option<Tracked>), _| {
            let (score, next) = flat.judge(s.as_ref(), 1.0, 0.99);
            (score, Some(next))
        });
        assert!(after.is_some_and(|t| t.spread >= MIN_SPREAD_SHARE * flat.spread && t.is_valid()));
        assert!(!Tracked { short: 1.0, mean: 0.0, spread: 0.0 }.is_valid());
        assert!(Tracking::new(0.0, 1.0, 0.0, 0.1).is_err() && Tracking::new(0.0, 1.0, 1.0, 1.0).is_err());
    }
}
