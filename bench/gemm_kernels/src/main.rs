//! Times single-threaded `gemm::gemm` (C = A B, f32, row-major) on the matrix products of fame's learners:
//! the DQN paper network's hidden layer forward (64x2048 by 2048x256) and its two backward products, a SAC
//! 2x256 layer at batch 256, and a Nature-CNN-sized product. Run it twice, with and without `--features v4`.
//!
//! `-- layouts`: the same products with their operands stored as fame's passes hold them (a weight `(out,
//! in)` read transposed, an activation or its gradient stored transposed, the product written transposed),
//! in alternating rounds, to see which layouts make `gemm` repack an operand (docs/BENCHMARKS.md).
//!
//! `-- ppo-chunks`: PPO's first two convolutions over a half-minibatch whole against in chunks of 8 frames
//! (why `ppo_grad` makes conv1's patches a chunk at a time).
//!
//! `-- ppo-layouts`: every product of PPO's update over a half-minibatch (128 frames) in the layout
//! `ppo::grad` holds it, beside the other layouts of the same product (which operand `gemm` packs).

use std::time::Instant;

fn time_gemm(label: &str, m: usize, k: usize, n: usize, reps: usize) {
    time_gemm_t(label, m, k, n, reps, false, false)
}

/// `time_gemm` with `A` stored transposed (`k x m` row-major) when `a_t`, `B` stored transposed (`n x k`) when `b_t`.
fn time_gemm_t(label: &str, m: usize, k: usize, n: usize, reps: usize, a_t: bool, b_t: bool) {
    time_gemm_tc(label, m, k, n, reps, a_t, b_t, false)
}

/// ... and `C` stored column-major (`n x m` row-major) when `c_t`.
#[allow(clippy::too_many_arguments)]
fn time_gemm_tc(label: &str, m: usize, k: usize, n: usize, reps: usize, a_t: bool, b_t: bool, c_t: bool) {
    let (c_cs, c_rs) = if c_t { (m as isize, 1) } else { (1, n as isize) };
    let (a_cs, a_rs) = if a_t { (m as isize, 1) } else { (1, k as isize) };
    let (b_cs, b_rs) = if b_t { (k as isize, 1) } else { (1, n as isize) };
    let a: Vec<f32> = (0..m * k).map(|i| (i % 7) as f32 * 0.1).collect();
    let b: Vec<f32> = (0..k * n).map(|i| (i % 5) as f32 * 0.1).collect();
    let mut c = vec![0f32; m * n];
    let mut run = || {
        // SAFETY: the pointers and strides describe the three row-major buffers above, which outlive the call.
        unsafe {
            gemm::gemm(
                m, n, k, c.as_mut_ptr(), c_cs, c_rs, false, a.as_ptr(), a_cs, a_rs, b.as_ptr(), b_cs, b_rs,
                0.0f32, 1.0f32, false, false, false, gemm::Parallelism::None,
            )
        }
    };
    for _ in 0..reps / 10 + 1 {
        run();
    }
    let start = Instant::now();
    for _ in 0..reps {
        run();
    }
    let secs = start.elapsed().as_secs_f64() / reps as f64;
    let layout = format!("{}{}", if a_t { "A^T" } else { "A" }, if b_t { " B^T" } else { " B" }) + if c_t { " C^T" } else { "" };
    println!("{label:<28} {layout:<8} {m:>5}x{k:<5}x{n:>5}  {:>8.3} ms  {:>6.1} GFLOP/s", secs * 1e3, 2.0 * (m * k * n) as f64 / secs / 1e9);
}

/// conv2's weight gradient `dW (64, 512) = dA^T X` as two products of 32 output channels each (`gemm` reads the
/// patches `X` unpacked when the product has at most 48 columns after its transpose), and over 16 chunks of 8
/// frames' rows accumulated.
fn conv2_dw_split(reps: usize) {
    let (f, rows, k) = (64usize, 10368usize, 512usize);
    let d_a: Vec<f32> = (0..rows * f).map(|i| (i % 7) as f32 * 0.1).collect();
    let x: Vec<f32> = (0..rows * k).map(|i| (i % 5) as f32 * 0.1).collect();
    let mut dw = vec![0f32; f * k];
    let call = |dw: &mut [f32], c0: usize, c: usize, r0: usize, r: usize, acc: bool| unsafe {
        gemm::gemm(
            c, k, r, dw.as_mut_ptr().add(c0 * k), 1, k as isize, acc, d_a.as_ptr().add(r0 * f + c0), f as isize, 1,
            x.as_ptr().add(r0 * k), 1, k as isize, 1.0f32, 1.0f32, false, false, false, gemm::Parallelism::None,
        )
    };
    for (label, split, chunks) in [("conv2 dW: 2 x 32 channels", 2usize, 1usize), ("conv2 dW: 16 row chunks", 1, 16), ("conv2 dW: 2 x 32, 16 chunks", 2, 16)] {
        let run = |dw: &mut [f32]| {
            for s in 0..split {
                for c in 0..chunks {
                    let r = rows / chunks;
                    call(dw, s * f / split, f / split, c * r, r, c > 0);
                }
            }
        };
        run(&mut dw);
        let start = Instant::now();
        for _ in 0..reps {
            run(&mut dw);
        }
        let secs = start.elapsed().as_secs_f64() / reps as f64;
        println!("{label:<37} {f:>5}x{rows:<5}x{k:>5}  {:>8.3} ms  {:>6.1} GFLOP/s", secs * 1e3, 2.0 * (f * k * rows) as f64 / secs / 1e9);
    }
}

/// conv1 over a chunk of 8 frames as products over a space-to-depth image `S (8, 21, 21, 4*4*4)`: the rows of
/// `S` shifted by a kernel block's offset in pixels are that block's patches (on a 21x21 grid whose last row and
/// column are thrown away), so no patches are made. Four products, one per 4x4 block `(qy, qx)` of the 8x8
/// kernel (`K = 64`), or two, one per kernel row of blocks `qy`, each row of `S` read 128 values long (the pixel
/// and its right neighbour, `K = 128`); the forward `A (8*441, 32) += S_q W_q^T` (or written transposed,
/// `A^T = W_q S_q^T`, which makes `gemm` pack the cells), the weight gradient `dW_q = dA^T S_q`. GFLOP/s are of
/// the 400 positions' work.
fn conv1_space_to_depth(reps: usize) {
    let (rows, c, f) = (8 * 441usize, 64usize, 32usize);
    let s: Vec<f32> = (0..(rows + 22) * c).map(|i| (i % 7) as f32 * 0.1).collect();
    let w: Vec<f32> = (0..4 * f * c).map(|i| (i % 5) as f32 * 0.1).collect();
    let mut a = vec![0f32; rows * f];
    let mut dw = vec![0f32; 4 * f * c];
    // (pixel offset, block width in cells) of each product: four single blocks, or two rows of two.
    let singles: &[(usize, usize)] = &[(0, 1), (1, 1), (21, 1), (22, 1)];
    let pairs: &[(usize, usize)] = &[(0, 2), (21, 2)];
    let forward = |a: &mut [f32], blocks: &[(usize, usize)], transposed: bool| {
        for (q, &(shift, width)) in blocks.iter().enumerate() {
            let (k, w) = (width * c, w.as_ptr().wrapping_add(q * f * width * c));
            let (dst_cs, dst_rs) = if transposed { (rows as isize, 1) } else { (1, f as isize) };
            // SAFETY: the views stay inside `a`, `s` (padded by 22 cells) and `w`.
            unsafe {
                gemm::gemm(
                    rows, f, k, a.as_mut_ptr(), dst_cs, dst_rs, q > 0, s.as_ptr().add(shift * c), 1, c as isize, w, k as isize, 1,
                    1.0f32, 1.0f32, false, false, false, gemm::Parallelism::None,
                )
            }
        }
    };
    let grad = |dw: &mut [f32], a: &[f32], blocks: &[(usize, usize)]| {
        for (q, &(shift, width)) in blocks.iter().enumerate() {
            let k = width * c;
            // SAFETY: as above.
            unsafe {
                gemm::gemm(
                    f, k, rows, dw.as_mut_ptr().add(q * f * k), 1, k as isize, false, a.as_ptr(), f as isize, 1,
                    s.as_ptr().add(shift * c), 1, c as isize, 1.0f32, 1.0f32, false, false, false, gemm::Parallelism::None,
                )
            }
        }
    };
    let time = |label: &str, run: &mut dyn FnMut()| {
        run();
        let start = Instant::now();
        for _ in 0..reps {
            run();
        }
        let secs = start.elapsed().as_secs_f64() / reps as f64;
        println!("{label:<37}{:>8.3} ms  {:>6.1} GFLOP/s", secs * 1e3, 2.0 * (3200 * 256 * 32) as f64 / secs / 1e9);
    };
    time("conv1 fwd 8 fr: 2 x S_qy W_qy^T", &mut || forward(&mut a, pairs, false));
    time("conv1 fwd 8 fr: 2 x W_qy S_qy^T", &mut || forward(&mut a, pairs, true));
    time("conv1 fwd 8 fr: 4 x S_q W_q^T", &mut || forward(&mut a, singles, false));
    time("conv1 dW 8 fr: 2 x dA^T S_qy", &mut || grad(&mut dw, &a, pairs));
    time("conv1 dW 8 fr: 4 x dA^T S_q", &mut || grad(&mut dw, &a, singles));
}

fn main() {
    if std::env::args().any(|a| a == "ppo-chunks") {
        // PPO's conv1 and conv2 over a half-minibatch of 128 frames (conv1's patches 52 MB, conv2's 21 MB)
        // against the same in chunks of 8 frames, x 16 to compare: forward, weight gradient (the gradient
        // stored (n*P, F), read transposed) and conv2's input gradient.
        for _ in 0..4 {
            time_gemm_t("PPO conv1 fwd, 128 frames", 51200, 256, 32, 5, false, true);
            time_gemm_t("PPO conv1 fwd, 8 frames", 3200, 256, 32, 80, false, true);
            time_gemm_t("PPO conv1 grad, 128 frames", 32, 51200, 256, 5, true, false);
            time_gemm_t("PPO conv1 grad, 8 frames", 32, 3200, 256, 80, true, false);
            time_gemm_t("PPO conv2 fwd, 128 frames", 10368, 512, 64, 5, false, true);
            time_gemm_t("PPO conv2 fwd, 8 frames", 648, 512, 64, 80, false, true);
            time_gemm_t("PPO conv2 grad, 128 frames", 64, 10368, 512, 5, true, false);
            time_gemm_t("PPO conv2 grad, 8 frames", 64, 648, 512, 80, true, false);
            time_gemm("PPO conv2 input grad, 128", 10368, 64, 512, 5);
            time_gemm("PPO conv2 input grad, 8", 648, 64, 512, 80);
        }
        return;
    }
    if std::env::args().any(|a| a == "ppo-layouts") {
        // m x k x n of C = A B; a_t: A stored (k, m); b_t: B stored (n, k); c_t: C stored (n, m).
        for _ in 0..3 {
            time_gemm_t("conv1 fwd 8 fr: X W^T", 3200, 256, 32, 100, false, true);
            time_gemm_t("conv1 dW 8 fr: dA^T X", 32, 3200, 256, 100, true, false);
            conv1_space_to_depth(100);
            time_gemm_t("conv2 fwd: X W^T", 10368, 512, 64, 10, false, true);
            time_gemm_t("conv2 dW: dA^T X", 64, 10368, 512, 10, true, false);
            time_gemm_tc("conv2 dW: (X^T dA)^T", 512, 10368, 64, 10, true, false, true);
            conv2_dw_split(10);
            time_gemm("conv2 dX: dA W", 10368, 64, 512, 10);
            time_gemm_tc("conv3 fwd: W X^T (now)", 64, 576, 6272, 10, false, true, false);
            time_gemm_t("conv3 fwd: X W^T", 6272, 576, 64, 10, false, true);
            time_gemm("conv3 dW: dT X (now)", 64, 6272, 576, 10);
            time_gemm_t("conv3 dW: dA^T X", 64, 6272, 576, 10, true, false);
            time_gemm_t("conv3 dX: dT^T W (now)", 6272, 64, 576, 10, true, false);
            time_gemm("conv3 dX: dA W", 6272, 64, 576, 10);
            time_gemm_t("fc fwd: x W^T (now)", 128, 3136, 512, 20, false, true);
            time_gemm_tc("fc fwd: into (H, n)", 128, 3136, 512, 20, false, true, true);
            time_gemm_t("fc dW: dh^T x (now)", 512, 128, 3136, 20, true, false);
            time_gemm_tc("fc dW: into (in, out)", 512, 128, 3136, 20, true, false, true);
            time_gemm("fc dx: dh W (now)", 128, 512, 3136, 20);
            time_gemm_tc("fc dx: into (in, n)", 128, 512, 3136, 20, false, false, true);
            println!();
        }
        return;
    }
    if std::env::args().any(|a| a == "layouts") {
        for _ in 0..6 {
            // The DQN hidden layer's forward: x W^T (gemm repacks the 2 MB weight), the same written transposed
            // (hidden_t = W x^T, what trainers' dqn::grad does), and x W_io with the weight stored (in, out).
            time_gemm_t("DQN fwd x W^T", 64, 2048, 256, 200, false, true);
            time_gemm_tc("DQN fwd x W^T into (H, n)", 64, 2048, 256, 200, false, true, true);
            time_gemm("DQN fwd x W_io", 64, 2048, 256, 200);
            // Its backward: the weight gradient from dy stored (n, H) or (H, n); the input gradient.
            time_gemm_t("DQN weight grad dy^T x", 256, 64, 2048, 200, true, false);
            time_gemm("DQN weight grad dy_t x", 256, 64, 2048, 200);
            time_gemm("DQN input grad dy W", 64, 256, 2048, 200);
            // The convolution over the patches: W X^T (F, n*P) against X W^T (n*P, F).
            time_gemm_t("DQN conv W X^T", 32, 63, 4096, 200, false, true);
            time_gemm_t("DQN conv X W^T", 4096, 63, 32, 200, false, true);
            // Its weight gradient from dconv stored (F, n*P) or (n*P, F), against the patches X (n*P, K).
            time_gemm("DQN conv grad dconv_t X", 32, 4096, 63, 200);
            time_gemm_t("DQN conv grad dconv^T X", 32, 4096, 63, 200, true, false);
            // The Nature CNN's fc at a minibatch of 256, as x W^T and written transposed.
            time_gemm_t("PPO fc x W^T", 256, 3136, 512, 20, false, true);
            time_gemm_tc("PPO fc x W^T into (H, n)", 256, 3136, 512, 20, false, true, true);
            // A SAC layer, x W^T against x W_io.
            time_gemm_t("SAC fwd x W^T", 256, 256, 256, 200, false, true);
            time_gemm("SAC fwd x W_io", 256, 256, 256, 200);
        }
        return;
    }
    println!("gemm kernels: {}", if cfg!(feature = "v4") { "x86-v4 (AVX-512 when the CPU has it)" } else { "default (AVX2)" });
    time_gemm("DQN hidden forward", 64, 2048, 256, 300);
    time_gemm("DQN hidden weight grad", 256, 64, 2048, 300);
    time_gemm("DQN hidden input grad", 64, 256, 2048, 300);
    time_gemm("SAC 256x256 layer, batch 256", 256, 256, 256, 300);
    time_gemm("Nature CNN fc, 1024 samples", 1024, 3136, 512, 10);
}
