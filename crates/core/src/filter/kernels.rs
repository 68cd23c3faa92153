//! The per-input passes of a step, shared by the roles. Compiled for the same CPU levels as the
//! layer kernels, one value at a time, so every version gives the same result.

/// Whether every value is finite: a branch-free pass; the index of a bad value is looked for
/// only when there is one.
#[multiversion::multiversion(targets("x86_64+avx512f", "x86_64+avx2", "x86_64+sse4.1"))]
pub(super) fn all_finite(frame: &[f32]) -> bool {
    frame.iter().fold(true, |ok, v| ok & v.is_finite())
}

/// Whether every value is 0: branch-free, so it vectorises.
#[multiversion::multiversion(targets("x86_64+avx512f", "x86_64+avx2", "x86_64+sse4.1"))]
pub(super) fn all_zero(values: &[f32]) -> bool {
    values.iter().fold(true, |zero, &v| zero & (v == 0.0))
}

/// `|x − e|` per input.
#[multiversion::multiversion(targets("x86_64+avx512f", "x86_64+avx2", "x86_64+sse4.1"))]
pub(super) fn abs_difference(frame: &[f32], expected: &[f32]) -> Vec<f32> {
    frame.iter().zip(expected).map(|(x, e)| (x - e).abs()).collect()
}

pub(super) fn mean(values: &[f32]) -> f32 {
    crate::net::sum(values) / values.len().max(1) as f32
}
