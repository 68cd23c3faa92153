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
}
