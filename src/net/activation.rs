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
            Activation::Tanh => z.tanh(),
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
        if self != Activation::Linear {
            for v in values {
                *v = self.apply(*v);
            }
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
