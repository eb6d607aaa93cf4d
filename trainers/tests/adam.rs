//! The in-place Adam against candle-nn's AdamW (weight decay 0) and against a hand-computed first step.

use candle_core::{Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use fame_trainers::adam::{Adam, AdamParams};

const W0: [f32; 12] = [0.5, -1.0, 2.0, 0.25, -0.75, 1.5, 0.0, 3.0, -2.5, 0.1, 0.9, -0.3];
const B0: [f32; 3] = [0.2, -0.4, 1.1];

fn vars() -> (Var, Var) {
    let dev = Device::Cpu;
    let w = Var::from_tensor(&Tensor::from_slice(&W0, (3, 4), &dev).unwrap()).unwrap();
    let b = Var::from_tensor(&Tensor::from_slice(&B0, 3, &dev).unwrap()).unwrap();
    (w, b)
}

/// A small quadratic with a matrix product (so one gradient comes through a transposed operand):
/// `sum((x W^T + b - y)^2) + sum(c * (W - T)^2)`.
fn loss(w: &Var, b: &Var) -> Tensor {
    let dev = Device::Cpu;
    let x = Tensor::from_slice(&[1.0f32, 0.0, -1.0, 2.0, 0.5, 0.5, 1.0, -1.0], (2, 4), &dev).unwrap();
    let y = Tensor::from_slice(&[1.0f32, -2.0, 0.5, 0.0, 1.0, 2.0], (2, 3), &dev).unwrap();
    let t = Tensor::from_slice(&[0.1f32; 12], (3, 4), &dev).unwrap();
    let c = Tensor::from_slice(&[1.0f32, 2.0, 0.5, 3.0, 1.0, 1.0, 0.25, 4.0, 1.0, 2.0, 1.0, 0.5], (3, 4), &dev).unwrap();
    let fit = x.matmul(&w.as_tensor().t().unwrap()).unwrap().broadcast_add(b.as_tensor()).unwrap();
    let a = (fit - y).unwrap().sqr().unwrap().sum_all().unwrap();
    let r = ((w.as_tensor() - t).unwrap().sqr().unwrap() * c).unwrap().sum_all().unwrap();
    (a + r).unwrap()
}

fn values(v: &Var) -> Vec<f32> {
    v.as_tensor().flatten_all().unwrap().to_vec1().unwrap()
}

#[test]
fn three_steps_equal_candle_adamw_without_weight_decay() {
    for lr in [1e-3, 0.05] {
        let (w1, b1) = vars();
        let (w2, b2) = vars();
        let mut ours = Adam::new(vec![w1.clone(), b1.clone()], AdamParams { lr, ..AdamParams::default() }).unwrap();
        let mut theirs = AdamW::new(
            vec![w2.clone(), b2.clone()],
            ParamsAdamW { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 },
        )
        .unwrap();
        for step in 1..=3 {
            ours.backward_step(&loss(&w1, &b1)).unwrap();
            theirs.backward_step(&loss(&w2, &b2)).unwrap();
            for (a, b) in [(&w1, &w2), (&b1, &b2)] {
                for (x, y) in values(a).iter().zip(values(b)) {
                    assert!((x - y).abs() <= 1e-6, "lr {lr} step {step}: {x} vs candle {y}");
                    // Same f32 operations in the same order: bit for bit equal.
                    assert_eq!(x.to_bits(), y.to_bits(), "lr {lr} step {step}: {x} vs candle {y}");
                }
            }
        }
        assert_eq!(ours.step_count(), 3);
        // The parameters moved (the comparison is not vacuous).
        assert!(values(&w1).iter().zip(W0).any(|(x, y)| (x - y).abs() > 0.5 * lr as f32));
    }
}

/// Gradient of `loss` at (W0, B0), computed by candle's autograd on a fresh copy.
fn grads_at_start() -> (Vec<f32>, Vec<f32>) {
    let (w, b) = vars();
    let g = loss(&w, &b).backward().unwrap();
    let gw = g.get(w.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
    let gb = g.get(b.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
    (gw, gb)
}

#[test]
fn first_step_is_lr_times_g_over_abs_g_plus_eps() {
    let lr = 0.01f64;
    let (gw, gb) = grads_at_start();
    // Check the gradient itself by hand for the bias: d/db = 2 * sum_rows (x W^T + b - y).
    let x = [[1.0f32, 0.0, -1.0, 2.0], [0.5, 0.5, 1.0, -1.0]];
    let y = [[1.0f32, -2.0, 0.5], [0.0, 1.0, 2.0]];
    for j in 0..3 {
        let mut s = 0.0;
        for i in 0..2 {
            let fit: f32 = (0..4).map(|k| x[i][k] * W0[j * 4 + k]).sum::<f32>() + B0[j];
            s += 2.0 * (fit - y[i][j]);
        }
        assert!((gb[j] - s).abs() < 1e-5, "bias gradient {j}: {} vs hand {s}", gb[j]);
    }
    let (w, b) = vars();
    let mut opt = Adam::new(vec![w.clone(), b.clone()], AdamParams { lr, ..AdamParams::default() }).unwrap();
    opt.backward_step(&loss(&w, &b)).unwrap();
    for (var, start, g) in [(&w, &W0[..], &gw), (&b, &B0[..], &gb)] {
        for ((p, p0), g) in values(var).iter().zip(start).zip(g.iter()) {
            let want = *p0 as f64 - lr * *g as f64 / ((*g as f64).abs() + 1e-8);
            assert!((*p as f64 - want).abs() < 1e-6, "{p} vs {want} (g {g})");
        }
    }
    // After reset() the next step is again a first step: from the moved point, p moves by
    // lr' * g / (|g| + eps) with the gradient g there and the new learning rate lr'.
    let (gw1, _) = {
        let g = loss(&w, &b).backward().unwrap();
        (g.get(w.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap(), ())
    };
    let before = values(&w);
    opt.reset();
    assert_eq!(opt.step_count(), 0);
    opt.set_learning_rate(2.0 * lr);
    assert_eq!(opt.learning_rate(), 2.0 * lr);
    opt.backward_step(&loss(&w, &b)).unwrap();
    for ((p, p0), g) in values(&w).iter().zip(before).zip(gw1) {
        let want = p0 as f64 - 2.0 * lr * g as f64 / ((g as f64).abs() + 1e-8);
        assert!((*p as f64 - want).abs() < 1e-6, "after reset: {p} vs {want}");
    }
}

#[test]
fn weight_decay_is_added_to_the_gradient_as_in_torch_adam() {
    let (lr, wd) = (0.01f64, 0.5f64);
    let (gw, _) = grads_at_start();
    let (w, b) = vars();
    let mut opt = Adam::new(vec![w.clone(), b.clone()], AdamParams { lr, weight_decay: wd, ..AdamParams::default() }).unwrap();
    opt.backward_step(&loss(&w, &b)).unwrap();
    for ((p, p0), g) in values(&w).iter().zip(W0).zip(gw) {
        let g = g as f64 + wd * p0 as f64;
        let want = p0 as f64 - lr * g / (g.abs() + 1e-8);
        assert!((*p as f64 - want).abs() < 1e-6, "{p} vs {want}");
    }
}

#[test]
fn variables_without_gradient_are_left_alone() {
    let (w, b) = vars();
    let unused = Var::from_tensor(&Tensor::from_slice(&[1.0f32, 2.0], 2, &Device::Cpu).unwrap()).unwrap();
    let mut opt = Adam::new(vec![w.clone(), b.clone(), unused.clone()], AdamParams::default()).unwrap();
    opt.backward_step(&loss(&w, &b)).unwrap();
    assert_eq!(values(&unused), vec![1.0, 2.0]);
    assert_ne!(values(&b), B0.to_vec());
}

#[test]
fn steps_with_gradient_slices_equal_steps_with_the_gradient_store() {
    let (w1, b1) = vars();
    let (w2, b2) = vars();
    let params = AdamParams { lr: 0.05, weight_decay: 0.01, ..AdamParams::default() };
    let mut store_steps = Adam::new(vec![w1.clone(), b1.clone()], params).unwrap();
    let mut slice_steps = Adam::new(vec![w2.clone(), b2.clone()], params).unwrap();
    for _ in 0..3 {
        store_steps.backward_step(&loss(&w1, &b1)).unwrap();
        let grads = loss(&w2, &b2).backward().unwrap();
        let g: Vec<Vec<f32>> =
            [&w2, &b2].iter().map(|v| grads.get(v.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap()).collect();
        slice_steps.step_slices(&[&g[0], &g[1]]).unwrap();
        for (a, b) in [(&w1, &w2), (&b1, &b2)] {
            let bits = |v: &Var| values(v).iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(a), bits(b));
        }
    }
    assert_eq!(slice_steps.step_count(), 3);
    // A gradient list of the wrong length is refused, and nothing moves.
    let before = values(&w2);
    assert!(slice_steps.step_slices(&[&[0.0; 12]]).is_err());
    assert_eq!(values(&w2), before);
    assert_eq!(slice_steps.step_count(), 3);
}

/// A mask set after some steps (PackNet's pruning): the held elements keep their bits from then on, even
/// with weight decay and momentum from the earlier steps; the others and a variable without a mask keep
/// training; masks of the wrong size or count are refused.
#[test]
fn masked_elements_keep_their_bits_and_the_rest_step_as_before() {
    let params = AdamParams { lr: 0.05, weight_decay: 0.01, ..AdamParams::default() };
    let (w1, b1) = vars();
    let mut masked = Adam::new(vec![w1.clone(), b1.clone()], params).unwrap();
    for _ in 0..2 {
        masked.backward_step(&loss(&w1, &b1)).unwrap();
    }
    let keep: Vec<f32> = (0..12).map(|i| (i % 3 != 0) as u8 as f32).collect();
    masked.set_masks(vec![Some(keep.clone()), None]).unwrap();
    assert!(masked.has_masks());
    let held = values(&w1);
    for _ in 0..3 {
        masked.backward_step(&loss(&w1, &b1)).unwrap();
    }
    let after = values(&w1);
    for i in 0..12 {
        if keep[i] == 0.0 {
            assert_eq!(after[i].to_bits(), held[i].to_bits(), "held element {i} moved");
        } else {
            assert_ne!(after[i], held[i], "element {i} did not train");
        }
    }
    assert_ne!(values(&b1), B0.to_vec(), "the unmasked bias trains");
    assert!(masked.set_masks(vec![Some(vec![1.0; 5]), None]).is_err(), "a mask of the wrong size is refused");
    assert!(masked.set_masks(vec![None]).is_err(), "a mask per variable");
}

/// Two threads step a large parameter (and its mask) in halves: every bit as one thread does.
#[test]
fn a_parallel_step_equals_a_serial_one_bit_for_bit() {
    let n = (1 << 18) + 3; // odd, and above the size from which the halves go to two threads
    let start: Vec<f32> = (0..n).map(|i| ((i * 37 % 101) as f32 - 50.0) / 25.0).collect();
    let mask: Vec<f32> = (0..n).map(|i| (i % 3 != 0) as u8 as f32).collect();
    let bits = |v: &Var| v.as_tensor().to_vec1::<f32>().unwrap().iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let mut results = Vec::new();
    for parallel in [false, true] {
        let var = Var::from_tensor(&Tensor::from_slice(&start, n, &Device::Cpu).unwrap()).unwrap();
        let mut opt = Adam::new(vec![var.clone()], AdamParams { lr: 0.01, weight_decay: 0.1, ..AdamParams::default() }).unwrap();
        opt.set_parallel(parallel);
        for step in 0..4 {
            if step == 2 {
                opt.set_masks(vec![Some(mask.clone())]).unwrap();
            }
            let grad: Vec<f32> = (0..n).map(|i| ((i + step) % 17) as f32 * 0.1 - 0.8).collect();
            opt.step_slices(&[&grad]).unwrap();
        }
        results.push(bits(&var));
    }
    assert_ne!(results[0], start.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), "the steps moved nothing");
    assert_eq!(results[0], results[1]);
}
