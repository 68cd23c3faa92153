/// The unit types a dense layer can have.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Activation {
    Tanh,
    Logistic,
    Linear,
}

impl Activation {
    #[inline]
    pub fn apply(self, z: f32) -> f32 {
        match self {
            Activation::Tanh => tanh(z),
            Activation::Logistic => 1.0 / (1.0 + (-z).exp()),
            Activation::Linear => z,
        }
    }

    /// The derivative `f'(z)` written in terms of the unit's output `y = f(z)`, which is what
    /// back-propagation has at hand.
    #[inline]
    pub fn derivative_from_output(self, y: f32) -> f32 {
        match self {
            Activation::Tanh => 1.0 - y * y,
            Activation::Logistic => y * (1.0 - y),
            Activation::Linear => 1.0,
        }
    }

    pub fn apply_slice(self, values: &mut [f32]) {
        match self {
            Activation::Tanh => tanh_slice(values),
            Activation::Logistic => values.iter_mut().for_each(|v| *v = self.apply(*v)),
            Activation::Linear => {}
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Activation::Tanh => "tanh",
            Activation::Logistic => "logistic",
            Activation::Linear => "linear",
        }
    }
}

/// Beyond this, tanh rounds to ±1 in f32.
const TANH_CLAMP: f32 = 7.905_311;
/// Odd numerator and even denominator of the rational approximation of tanh on
/// [−TANH_CLAMP, TANH_CLAMP] that Eigen and XLA use for f32.
const TANH_NUMERATOR: [f32; 7] =
    [4.893_524_6e-3, 6.372_619_3e-4, 1.485_722_4e-5, 5.122_297e-8, -8.604_672e-11, 2.000_188e-13, -2.760_768_5e-16];
const TANH_DENOMINATOR: [f32; 4] = [4.893_525e-3, 2.268_434_6e-3, 1.185_347e-4, 1.198_258_4e-6];

/// tanh as a ratio of two polynomials: multiplications, additions and one division, so a slice
/// of them vectorises, and every CPU gives the same bits (Rust never fuses a multiply-add).
/// libm's `tanhf` is one scalar call per value: 56 of them were a fifth of a wafer step. Its
/// error is at most 5e-7 (libm's 1e-7), far below what a trained unit resolves. Crates with a
/// vectorised tanh (rten-vecmath) fuse multiply-adds where the CPU has FMA, so a model's outputs
/// would depend on the machine.
#[inline(always)]
pub fn tanh(z: f32) -> f32 {
    let x = z.clamp(-TANH_CLAMP, TANH_CLAMP);
    let x2 = x * x;
    let [a1, a3, a5, a7, a9, a11, a13] = TANH_NUMERATOR;
    let [b0, b2, b4, b6] = TANH_DENOMINATOR;
    let p = x * (a1 + x2 * (a3 + x2 * (a5 + x2 * (a7 + x2 * (a9 + x2 * (a11 + x2 * a13))))));
    let q = b0 + x2 * (b2 + x2 * (b4 + x2 * b6));
    // Near zero, tanh(x) = x to within f32 precision.
    if x.abs() < 4e-4 {
        x
    } else {
        p / q
    }
}

#[multiversion::multiversion(targets("x86_64+avx512f", "x86_64+avx2", "x86_64+sse4.1"))]
fn tanh_slice(values: &mut [f32]) {
    for v in values {
        *v = tanh(*v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tanh_is_within_5e_7_of_the_exact_value_and_odd() {
        let mut worst = 0.0f64;
        // Every 7th f32 from 0 to 16: covers the polynomial, the clamp and the linear zone.
        for bits in (0..16.0f32.to_bits()).step_by(7) {
            let x = f32::from_bits(bits);
            let y = tanh(x);
            worst = worst.max((f64::from(y) - f64::from(x).tanh()).abs());
            assert_eq!(tanh(-x), -y, "tanh({x}) is not odd");
            assert!(y.abs() <= 1.0);
        }
        assert!(worst < 5e-7, "max error {worst:e}");
        assert_eq!(tanh(f32::INFINITY), 1.0);
        assert!(tanh(f32::NAN).is_nan());
    }

    #[test]
    fn the_slice_kernel_gives_the_scalar_bits() {
        let mut values: Vec<f32> = (0..1000).map(|i| (i as f32 - 500.0) * 0.021).collect();
        let expected: Vec<f32> = values.iter().map(|&v| tanh(v)).collect();
        tanh_slice(&mut values);
        assert_eq!(values, expected);
    }
}
