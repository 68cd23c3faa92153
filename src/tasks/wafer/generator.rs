//! Seeded plasma-etch runs: one optical-emission trace (520 nm, one sample a second) per wafer.
//!
//! A trace has the phases of an etch: the plasma strike (a fast rise with an overshoot), the
//! main etch (a plateau with a slight slope), the endpoint drop (the film clears and the
//! emission falls within a few seconds) and the over etch (a lower plateau). Values are
//! emission in arbitrary units, about 1 on the main-etch plateau of a clean chamber.
//!
//! Drift, within a maintenance cycle of 150–300 wafers: polymer deposits cloud the viewport
//! (the whole trace dims by up to ~22%), and wear of the electrode lengthens the main etch (the
//! endpoint comes up to ~6 s later), tilts the plateau and raises the over-etch level.
//! Independent slow random walks ride on top (gain ~1%, endpoint ~1.5 s, over-etch level ~5%),
//! so a single trace does not tell the chamber's state. Maintenance resets the wear to a
//! (slightly different) clean state. So over a run the drift is several times the smallest
//! fault. Sensor noise is 0.015 per sample, and the endpoint jitters by 0.3 s from wafer to wafer.
//!
//! Faults, each on [`FAULT_RATE`] of the wafers (10% in all), independent of the chamber:
//! - `endpoint`: the endpoint comes 4–8 s early or late (film thickness or etch rate off).
//! - `power_sag`: the RF generator sags: the main-etch emission dips by 10–20% over 15–35 s.
//! - `arc`: the plasma ignites with an arc: a spike of +0.25–0.6 lasting 1–3 s within the
//!   strike (seconds 1–6), where ignition arcs happen.
//! - `pressure_step`: the pressure controller settles off set-point after the endpoint: the
//!   over-etch level is 16–30% higher or lower.

use ndarray::Array2;
use rand::Rng;
use rand_distr::StandardNormal;

use crate::net::rng_from_seed;

/// Samples per wafer (seconds).
pub const TRACE_LEN: usize = 140;
pub const FAULT_TYPES: [&str; 4] = ["endpoint", "power_sag", "arc", "pressure_step"];
/// Probability that a wafer has each fault type.
pub const FAULT_RATE: f64 = 0.025;
/// Sensor noise (standard deviation per sample).
pub const NOISE: f32 = 0.015;
const STRIKE_END: f32 = 8.0;
const NOMINAL_ENDPOINT: f32 = 92.0;
const NOMINAL_OVER_ETCH: f32 = 0.35;
/// Wafers over which the drift terms reach their stated size.
const DRIFT_SCALE: f32 = 250.0;

/// The chamber's state for one wafer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Chamber {
    /// Viewport transmission: multiplies the whole trace.
    pub gain: f32,
    pub endpoint: f32,
    /// Main-etch plateau change over 100 s.
    pub slope: f32,
    pub over_etch: f32,
}

/// What goes wrong on one wafer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Fault {
    Endpoint { shift: f32 },
    PowerSag { start: f32, length: f32, depth: f32 },
    Arc { at: usize, width: usize, height: f32 },
    PressureStep { factor: f32 },
}

impl Fault {
    /// Index into [`FAULT_TYPES`].
    pub fn type_index(&self) -> usize {
        match self {
            Fault::Endpoint { .. } => 0,
            Fault::PowerSag { .. } => 1,
            Fault::Arc { .. } => 2,
            Fault::PressureStep { .. } => 3,
        }
    }
}

/// A run of wafers in processing order.
#[derive(Clone, Debug)]
pub struct WaferRun {
    /// One trace per row.
    pub traces: Array2<f32>,
    /// Per wafer, the fault type index (`None` = good wafer).
    pub labels: Vec<Option<usize>>,
    /// Per wafer, what went wrong (the fault's parameters).
    pub faults: Vec<Option<Fault>>,
    /// True on the first wafer after a maintenance.
    pub after_maintenance: Vec<bool>,
}

/// The noise-free trace of a chamber state.
pub fn ideal_trace(chamber: &Chamber) -> Vec<f32> {
    (0..TRACE_LEN)
        .map(|i| {
            let t = i as f32;
            let strike = (1.0 - (-t / 1.0).exp()) * (1.0 + 0.3 * (-(t - 2.0).powi(2) / 4.0).exp());
            let plateau = 1.0 + chamber.slope * (t - STRIKE_END) / 100.0;
            let before_endpoint = 1.0 / (1.0 + ((t - chamber.endpoint) / 1.5).exp());
            let level = chamber.over_etch + (plateau - chamber.over_etch) * before_endpoint;
            chamber.gain * strike * level
        })
        .collect()
}

fn apply_fault(trace: &mut [f32], chamber: &Chamber, fault: &Fault) {
    match *fault {
        Fault::Endpoint { shift } => {
            let shifted = Chamber { endpoint: chamber.endpoint + shift, ..*chamber };
            trace.copy_from_slice(&ideal_trace(&shifted));
        }
        Fault::PowerSag { start, length, depth } => {
            for (i, v) in trace.iter_mut().enumerate() {
                let u = (i as f32 - start) / length;
                if (0.0..=1.0).contains(&u) {
                    // Raised cosine: the generator sags and recovers smoothly.
                    *v *= 1.0 - depth * 0.5 * (1.0 - (2.0 * std::f32::consts::PI * u).cos());
                }
            }
        }
        Fault::Arc { at, width, height } => {
            for v in trace.iter_mut().skip(at).take(width) {
                *v += height;
            }
        }
        Fault::PressureStep { factor } => {
            let before_endpoint = |t: f32| 1.0 / (1.0 + ((t - chamber.endpoint) / 1.5).exp());
            for (i, v) in trace.iter_mut().enumerate() {
                let after = 1.0 - before_endpoint(i as f32);
                *v += after * chamber.gain * chamber.over_etch * (factor - 1.0);
            }
        }
    }
}

fn random_fault(rng: &mut impl Rng, chamber: &Chamber, fault_type: usize) -> Fault {
    let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    match fault_type {
        0 => Fault::Endpoint { shift: sign * rng.random_range(4.0..8.0) },
        1 => {
            let length = rng.random_range(15.0..35.0);
            Fault::PowerSag {
                start: rng.random_range(15.0..chamber.endpoint - length - 5.0),
                length,
                depth: rng.random_range(0.1..0.2),
            }
        }
        2 => Fault::Arc {
            at: rng.random_range(1..STRIKE_END as usize - 2),
            width: rng.random_range(1..=3),
            height: rng.random_range(0.25..0.6),
        },
        _ => Fault::PressureStep { factor: 1.0 + sign * rng.random_range(0.16..0.3) },
    }
}

fn gaussian(rng: &mut impl Rng, sd: f32) -> f32 {
    sd * rng.sample::<f32, _>(StandardNormal)
}

/// `wafers` wafers from a chamber that starts at a random point of its maintenance cycle.
pub fn generate(wafers: usize, seed: u64) -> WaferRun {
    let mut rng = rng_from_seed(seed);
    let mut traces = Array2::zeros((wafers, TRACE_LEN));
    let mut labels = Vec::with_capacity(wafers);
    let mut after_maintenance = Vec::with_capacity(wafers);
    let mut faults = Vec::with_capacity(wafers);

    let mut cycle = rng.random_range(150..300);
    let mut age = rng.random_range(0..cycle);
    let mut clean = (rng.random_range(0.98..1.02), rng.random_range(-1.0..1.0));
    let mut walk = [0.0f32; 3];
    for w in 0..wafers {
        let reset = age >= cycle;
        if reset {
            cycle = rng.random_range(150..300);
            age = 0;
            clean = (rng.random_range(0.98..1.02), rng.random_range(-1.0..1.0));
        }
        after_maintenance.push(reset && w > 0);
        // Mean-reverting walks, independent of the wear, so their spread stays bounded: gain
        // (about 1%), endpoint (about 1.5 s) and over-etch level (about 5%).
        for (v, (keep, sd)) in walk.iter_mut().zip([(0.98, 0.002), (0.997, 0.12), (0.997, 0.004)]) {
            *v = keep * *v + gaussian(&mut rng, sd);
        }
        let wear = age as f32 / DRIFT_SCALE;
        let chamber = Chamber {
            gain: clean.0 * (1.0 - 0.22 * wear) + walk[0],
            endpoint: NOMINAL_ENDPOINT + clean.1 + 6.0 * wear + walk[1] + gaussian(&mut rng, 0.3),
            slope: -0.03 - 0.06 * wear,
            over_etch: (NOMINAL_OVER_ETCH + 0.04 * wear) * (1.0 + walk[2]),
        };
        let mut trace = ideal_trace(&chamber);
        let drawn = rng.random::<f64>();
        let fault_type = (0..FAULT_TYPES.len()).find(|&k| drawn < FAULT_RATE * (k + 1) as f64);
        let fault = fault_type.map(|k| random_fault(&mut rng, &chamber, k));
        if let Some(f) = &fault {
            apply_fault(&mut trace, &chamber, f);
        }
        faults.push(fault);
        for (dst, v) in traces.row_mut(w).iter_mut().zip(&trace) {
            *dst = v + gaussian(&mut rng, NOISE);
        }
        labels.push(fault_type);
        age += 1;
    }
    WaferRun { traces, labels, faults, after_maintenance }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_run_and_faults_at_the_stated_rate() {
        let a = generate(4000, 3);
        let b = generate(4000, 3);
        assert_eq!(a.traces, b.traces);
        let faulty = a.labels.iter().filter(|l| l.is_some()).count() as f64 / 4000.0;
        assert!((faulty - 4.0 * FAULT_RATE).abs() < 0.02, "fault rate {faulty}");
        assert!(a.after_maintenance.iter().filter(|&&m| m).count() >= 10);
    }

    #[test]
    fn drift_over_a_cycle_exceeds_the_smallest_fault() {
        let clean = ideal_trace(&Chamber { gain: 1.0, endpoint: 92.0, slope: -0.03, over_etch: 0.35 });
        let worn = ideal_trace(&Chamber { gain: 0.8, endpoint: 97.0, slope: -0.08, over_etch: 0.39 });
        let drift: f32 = clean.iter().zip(&worn).map(|(a, b)| (a - b).abs()).sum();
        let chamber = Chamber { gain: 1.0, endpoint: 92.0, slope: -0.03, over_etch: 0.35 };
        let mut faulty = clean.clone();
        apply_fault(&mut faulty, &chamber, &Fault::PressureStep { factor: 1.16 });
        let fault: f32 = clean.iter().zip(&faulty).map(|(a, b)| (a - b).abs()).sum();
        assert!(drift > 3.0 * fault, "drift {drift}, smallest fault {fault}");
    }
}
