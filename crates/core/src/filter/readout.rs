//! Turning output units into task answers: Gaussian bumps read back by a least-squares fit, and
//! the targets that train them.

/// ALVINN's target spread: `exp(−(i − d)² / 10)`, i.e. a variance of 5 units².
pub const TARGET_SPREAD: f32 = 10.0;

/// The training target for a position `center` (in units) over `units` outputs.
pub fn gaussian_target(units: usize, center: f32) -> Vec<f32> {
    (0..units).map(|i| (-(i as f32 - center).powi(2) / TARGET_SPREAD).exp()).collect()
}

/// A Gaussian fitted to a row of output units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GaussianFit {
    /// Peak position, in units (fractional).
    pub center: f32,
    pub amplitude: f32,
    /// Root-mean-square residual over all units, relative to the fitted amplitude: near 0 for a
    /// clean single bump, large for a flat, noisy or double-peaked output.
    pub error: f32,
}

/// Least-squares fit of `a·exp(−(i − c)²/(2σ²))` around the strongest unit (Guo's weighted fit
/// of a parabola to the log outputs), then the residual over all units.
pub fn fit_gaussian(units: &[f32]) -> GaussianFit {
    let Some((peak, &top)) = units.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)) else {
        return GaussianFit { center: 0.0, amplitude: 0.0, error: f32::INFINITY };
    };
    const HALF_WINDOW: usize = 3;
    let lo = peak.saturating_sub(HALF_WINDOW);
    let hi = (peak + HALF_WINDOW).min(units.len() - 1);
    let floor = (top * 1e-3).max(1e-6);
    // Weighted normal equations for ln y = a + b·t + c·t², t relative to the peak, weights y².
    let mut s = [0.0f64; 5];
    let mut r = [0.0f64; 3];
    for (i, &y) in units.iter().enumerate().take(hi + 1).skip(lo) {
        if y <= floor {
            continue;
        }
        let t = i as f64 - peak as f64;
        let w = f64::from(y) * f64::from(y);
        let ly = f64::from(y).ln();
        let mut tp = 1.0;
        for k in s.iter_mut() {
            *k += w * tp;
            tp *= t;
        }
        r[0] += w * ly;
        r[1] += w * t * ly;
        r[2] += w * t * t * ly;
    }
    let (center, amplitude, spread) = match solve3([[s[0], s[1], s[2]], [s[1], s[2], s[3]], [s[2], s[3], s[4]]], r) {
        Some([a, b, c]) if c < 0.0 => {
            let offset = (-b / (2.0 * c)).clamp(-(HALF_WINDOW as f64), HALF_WINDOW as f64);
            let amplitude = (a + b * offset + c * offset * offset).exp();
            (peak as f64 + offset, amplitude, -1.0 / c)
        }
        _ => (peak as f64, f64::from(top), f64::from(TARGET_SPREAD)),
    };
    let amplitude = amplitude as f32;
    let spread = spread as f32;
    let center = center as f32;
    let residual: f32 = units
        .iter()
        .enumerate()
        .map(|(i, &y)| {
            let model = amplitude * (-(i as f32 - center).powi(2) / spread).exp();
            (y - model).powi(2)
        })
        .sum::<f32>()
        / units.len() as f32;
    let error = residual.sqrt() / amplitude.abs().max(1e-6);
    GaussianFit { center, amplitude, error }
}

/// Cramer's rule; `None` when the system is singular.
fn solve3(m: [[f64; 3]; 3], r: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(m);
    if d.abs() < 1e-12 {
        return None;
    }
    let mut out = [0.0; 3];
    for (col, value) in out.iter_mut().enumerate() {
        let mut mc = m;
        for row in 0..3 {
            mc[row][col] = r[row];
        }
        *value = det(mc) / d;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_fractional_centres() {
        for &c in &[0.0f32, 3.3, 15.5, 20.25, 31.0] {
            let fit = fit_gaussian(&gaussian_target(32, c));
            assert!((fit.center - c).abs() < 0.02, "centre {c} read back as {}", fit.center);
            assert!(fit.error < 0.01);
        }
    }

    #[test]
    fn noisy_outputs_still_fit_near_the_peak_and_report_error() {
        let mut units = gaussian_target(32, 12.4);
        for (i, u) in units.iter_mut().enumerate() {
            *u += if i % 2 == 0 { 0.05 } else { -0.05 };
        }
        let fit = fit_gaussian(&units);
        assert!((fit.center - 12.4).abs() < 0.3);
        let double: Vec<f32> = gaussian_target(32, 5.0).iter().zip(gaussian_target(32, 25.0)).map(|(a, b)| a + b).collect();
        assert!(fit_gaussian(&double).error > fit.error * 2.0);
    }

    #[test]
    fn empty_and_flat_outputs_do_not_panic() {
        assert!(fit_gaussian(&[]).error.is_infinite());
        let flat = fit_gaussian(&[0.0; 10]);
        assert!(flat.center.is_finite());
    }
}
