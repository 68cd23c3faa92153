use ndarray::{Array1, Array2, Zip};

use super::network::LayerGradient;
use super::Network;

/// How parameters move along their gradients.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Optimizer {
    /// Mini-batch gradient descent with classical momentum.
    Sgd { learning_rate: f32, momentum: f32 },
    /// Kingma & Ba (2015).
    Adam { learning_rate: f32, beta1: f32, beta2: f32, epsilon: f32 },
}

impl Optimizer {
    pub fn adam(learning_rate: f32) -> Self {
        Optimizer::Adam { learning_rate, beta1: 0.9, beta2: 0.999, epsilon: 1e-8 }
    }

    pub fn sgd(learning_rate: f32, momentum: f32) -> Self {
        Optimizer::Sgd { learning_rate, momentum }
    }

    pub(crate) fn check(&self) -> Result<(), &'static str> {
        let ok = match *self {
            Optimizer::Sgd { learning_rate, momentum } => learning_rate > 0.0 && (0.0..1.0).contains(&momentum),
            Optimizer::Adam { learning_rate, beta1, beta2, epsilon } => {
                learning_rate > 0.0 && (0.0..1.0).contains(&beta1) && (0.0..1.0).contains(&beta2) && epsilon > 0.0
            }
        };
        if ok {
            Ok(())
        } else {
            Err("learning rate must be positive and momentum/betas in [0, 1)")
        }
    }
}

struct Moments {
    first_w: Array2<f32>,
    first_b: Array1<f32>,
    second_w: Array2<f32>,
    second_b: Array1<f32>,
}

/// Per-parameter optimiser memory (velocities or Adam moments).
pub(crate) struct OptimizerState {
    optimizer: Optimizer,
    moments: Vec<Moments>,
    steps: i32,
}

impl OptimizerState {
    pub fn new(optimizer: Optimizer, net: &Network) -> Self {
        let moments = net
            .layers()
            .iter()
            .map(|l| Moments {
                first_w: Array2::zeros(l.weights().raw_dim()),
                first_b: Array1::zeros(l.bias().len()),
                second_w: Array2::zeros(l.weights().raw_dim()),
                second_b: Array1::zeros(l.bias().len()),
            })
            .collect();
        OptimizerState { optimizer, moments, steps: 0 }
    }

    /// Applies one update; `weight_decay` is an L2 penalty on weights (not biases).
    pub fn update(&mut self, net: &mut Network, grads: &[Option<LayerGradient>], weight_decay: f32) {
        self.steps += 1;
        for ((layer, grad), m) in net.layers_mut().iter_mut().zip(grads).zip(&mut self.moments) {
            let Some(grad) = grad else { continue };
            let (w, b) = layer.params_mut();
            match self.optimizer {
                Optimizer::Sgd { learning_rate, momentum } => {
                    Zip::from(&mut *w).and(&mut m.first_w).and(&grad.weights).for_each(|w, v, &g| {
                        *v = momentum * *v - learning_rate * (g + weight_decay * *w);
                        *w += *v;
                    });
                    Zip::from(&mut *b).and(&mut m.first_b).and(&grad.bias).for_each(|b, v, &g| {
                        *v = momentum * *v - learning_rate * g;
                        *b += *v;
                    });
                }
                Optimizer::Adam { learning_rate, beta1, beta2, epsilon } => {
                    let c1 = 1.0 - beta1.powi(self.steps);
                    let c2 = 1.0 - beta2.powi(self.steps);
                    let step = move |p: &mut f32, m1: &mut f32, m2: &mut f32, g: f32| {
                        *m1 = beta1 * *m1 + (1.0 - beta1) * g;
                        *m2 = beta2 * *m2 + (1.0 - beta2) * g * g;
                        *p -= learning_rate * (*m1 / c1) / ((*m2 / c2).sqrt() + epsilon);
                    };
                    Zip::from(&mut *w).and(&mut m.first_w).and(&mut m.second_w).and(&grad.weights).for_each(|w, m1, m2, &g| {
                        let g = g + weight_decay * *w;
                        step(w, m1, m2, g)
                    });
                    Zip::from(&mut *b)
                        .and(&mut m.first_b)
                        .and(&mut m.second_b)
                        .and(&grad.bias)
                        .for_each(|b, m1, m2, &g| step(b, m1, m2, g));
                }
            }
        }
    }
}
