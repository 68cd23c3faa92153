//! The network: gradients against finite differences, XOR, determinism, freezing.

use expectd::net::{fit, Activation, Loss, NetError, Network, Optimizer, Progress, Samples, TrainConfig, TrainEvent};
use ndarray::{array, Array2};

const ACTIVATIONS: [Activation; 3] = [Activation::Tanh, Activation::Logistic, Activation::Linear];

/// Central finite difference of the loss with respect to every parameter, against backprop.
fn check_gradients(hidden: Activation, output: Activation, loss: Loss) {
    let net = Network::random(3, &[(4, hidden), (3, output)], 7);
    let x = array![[0.5f32, -0.3, 0.8], [-0.9, 0.2, 0.1], [0.3, 0.7, -0.4]];
    let t = match loss {
        Loss::MeanSquared => array![[0.2f32, -0.1, 0.4], [0.9, 0.0, -0.5], [0.1, 0.3, 0.2]],
        Loss::SoftmaxCrossEntropy => array![[1.0f32, 0.0, 0.0], [0.0, 0.0, 1.0], [0.2, 0.5, 0.3]],
    };
    let (_, grads) = net.gradients(x.view(), t.view(), loss);
    let eps = 1e-2f32;
    for (li, grad) in grads.iter().enumerate() {
        let grad = grad.as_ref().expect("no layer is frozen");
        let layer = &net.layers()[li];
        for idx in 0..layer.weights().len() + layer.bias().len() {
            let perturbed = |delta: f32| {
                let mut layers = net.clone().into_layers();
                let (mut w, mut b) = (layers[li].weights().clone(), layers[li].bias().clone());
                if idx < w.len() {
                    let (r, c) = (idx / w.ncols(), idx % w.ncols());
                    w[[r, c]] += delta;
                } else {
                    b[idx - w.len()] += delta;
                }
                layers[li] = expectd::net::Dense::from_parts(w, b, layers[li].activation()).expect("same shape");
                let n = Network::from_layers(layers).expect("same shapes");
                f64::from(loss.value(n.forward_batch(x.view()).view(), t.view()))
            };
            let numeric = (perturbed(eps) - perturbed(-eps)) / (2.0 * f64::from(eps));
            let analytic = if idx < grad.weights.len() {
                f64::from(grad.weights[[idx / grad.weights.ncols(), idx % grad.weights.ncols()]])
            } else {
                f64::from(grad.bias[idx - grad.weights.len()])
            };
            let tolerance = 2e-3 + 2e-2 * numeric.abs().max(analytic.abs());
            assert!(
                (numeric - analytic).abs() <= tolerance,
                "{hidden:?}/{output:?}/{loss:?} layer {li} param {idx}: numeric {numeric} vs backprop {analytic}"
            );
        }
    }
}

#[test]
fn gradients_match_finite_differences_for_every_layer_type_and_loss() {
    for hidden in ACTIVATIONS {
        for output in ACTIVATIONS {
            check_gradients(hidden, output, Loss::MeanSquared);
        }
        check_gradients(hidden, Activation::Linear, Loss::SoftmaxCrossEntropy);
    }
}

fn xor() -> (Array2<f32>, Array2<f32>) {
    (array![[0.0, 0.0], [0.0, 1.0], [1.0, 0.0], [1.0, 1.0]], array![[0.0], [1.0], [1.0], [0.0]])
}

fn xor_config(optimizer: Optimizer, seed: u64) -> TrainConfig {
    TrainConfig {
        optimizer,
        batch_size: 4,
        max_epochs: 3000,
        patience: 3000,
        validation_fraction: 0.0,
        progress: None,
        ..TrainConfig::new(Loss::MeanSquared, seed)
    }
}

#[test]
fn learns_xor_with_adam_and_with_sgd_momentum() {
    let (x, t) = xor();
    for optimizer in [Optimizer::adam(0.05), Optimizer::sgd(0.5, 0.9)] {
        let mut net = Network::random(2, &[(4, Activation::Tanh), (1, Activation::Logistic)], 3);
        let report = fit(&mut net, Samples::new(x.view(), t.view()), None, &xor_config(optimizer, 3)).expect("trains");
        let y = net.forward_batch(x.view());
        for (out, target) in y.iter().zip(t.iter()) {
            assert!((out - target).abs() < 0.2, "{optimizer:?}: output {out} for target {target} ({report:?})");
        }
    }
}

#[test]
fn same_seed_gives_bit_identical_weights_and_another_seed_does_not() {
    let (x, t) = xor();
    let train = |seed| {
        let mut net = Network::random(2, &[(3, Activation::Tanh), (1, Activation::Linear)], seed);
        let config = TrainConfig { max_epochs: 50, ..xor_config(Optimizer::adam(0.01), seed) };
        fit(&mut net, Samples::new(x.view(), t.view()), None, &config).expect("trains");
        net
    };
    let (a, b, c) = (train(11), train(11), train(12));
    let bits =
        |n: &Network| n.layers().iter().flat_map(|l| l.weights().iter().chain(l.bias()).map(|v| v.to_bits())).collect::<Vec<_>>();
    assert_eq!(bits(&a), bits(&b));
    assert_ne!(bits(&a), bits(&c));
}

#[test]
fn frozen_layers_do_not_change_but_the_rest_trains() {
    let (x, t) = xor();
    let mut net = Network::random(2, &[(4, Activation::Tanh), (1, Activation::Linear)], 5);
    net.freeze_first(1, true);
    let before = net.clone();
    let config = TrainConfig { max_epochs: 20, ..xor_config(Optimizer::adam(0.05), 5) };
    fit(&mut net, Samples::new(x.view(), t.view()), None, &config).expect("trains");
    assert_eq!(net.layers()[0], before.layers()[0]);
    assert_ne!(net.layers()[1].weights(), before.layers()[1].weights());
}

#[test]
fn training_tells_its_progress_callback_each_epoch_and_the_end_and_trains_the_same() {
    let (x, t) = xor();
    let events = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let seen = events.clone();
    let progress = Progress::new(move |event| seen.lock().expect("not poisoned").push(event));
    let train = |progress| {
        let mut net = Network::random(2, &[(3, Activation::Tanh), (1, Activation::Linear)], 4);
        let config = TrainConfig { max_epochs: 30, patience: 10, progress, ..xor_config(Optimizer::adam(0.05), 4) };
        let report = fit(&mut net, Samples::new(x.view(), t.view()), None, &config).expect("trains");
        (net, report)
    };
    let (watched, report) = train(Some(progress));
    assert_eq!(train(None).0, watched, "a callback changes nothing");
    let events = events.lock().expect("not poisoned").clone();
    assert_eq!(events.len(), report.epochs_run + 1);
    for (i, event) in events[..report.epochs_run].iter().enumerate() {
        let TrainEvent::Epoch { epoch, max_epochs, train_loss, validation_loss } = *event else { panic!("{event:?}") };
        assert_eq!((epoch, max_epochs), (i + 1, 30));
        assert_eq!((train_loss, validation_loss), (report.train_losses[i], report.validation_losses[i]));
    }
    assert_eq!(events.last(), Some(&TrainEvent::Finished));
}

#[test]
fn early_stopping_keeps_the_best_validation_epoch() {
    let x = Array2::from_shape_fn((200, 4), |(i, j)| ((i * 7 + j * 3) % 11) as f32 / 11.0);
    let t = Array2::from_shape_fn((200, 1), |(i, _)| if i % 3 == 0 { 1.0 } else { 0.0 });
    let mut net = Network::random(4, &[(16, Activation::Tanh), (1, Activation::Linear)], 9);
    let config = TrainConfig { max_epochs: 400, patience: 5, validation_fraction: 0.25, ..xor_config(Optimizer::adam(0.05), 9) };
    let report = fit(&mut net, Samples::new(x.view(), t.view()), None, &config).expect("trains");
    assert!(report.epochs_run < 400, "patience should stop training early");
    assert_eq!(report.epochs_run - report.best_epoch, 5);
    let best = report.validation_losses[report.best_epoch - 1];
    assert!(report.validation_losses.iter().all(|&v| v >= best));
}

#[test]
fn bad_configurations_and_shapes_are_errors() {
    let (x, t) = xor();
    let mut net = Network::random(2, &[(2, Activation::Tanh), (1, Activation::Logistic)], 1);
    let samples = Samples::new(x.view(), t.view());
    let bad_lr = TrainConfig { optimizer: Optimizer::adam(0.0), ..xor_config(Optimizer::adam(0.1), 1) };
    assert!(matches!(fit(&mut net, samples, None, &bad_lr), Err(NetError::Config(_))));
    let ce = TrainConfig { loss: Loss::SoftmaxCrossEntropy, ..xor_config(Optimizer::adam(0.1), 1) };
    assert_eq!(fit(&mut net, samples, None, &ce), Err(NetError::SoftmaxNeedsLinearOutput));
    let wide = Array2::zeros((4, 3));
    assert!(matches!(
        fit(&mut net, Samples::new(wide.view(), t.view()), None, &xor_config(Optimizer::adam(0.1), 1)),
        Err(NetError::DataWidth { .. })
    ));
}
