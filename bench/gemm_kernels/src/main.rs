//! Times single-threaded `gemm::gemm` (C = A B, f32, row-major) on the matrix products of fame's learners:
//! the DQN paper network's hidden layer forward (64x2048 by 2048x256) and its two backward products, a SAC
//! 2x256 layer at batch 256, and a Nature-CNN-sized product. Run it twice, with and without `--features v4`.

use std::time::Instant;

fn time_gemm(label: &str, m: usize, k: usize, n: usize, reps: usize) {
    let a: Vec<f32> = (0..m * k).map(|i| (i % 7) as f32 * 0.1).collect();
    let b: Vec<f32> = (0..k * n).map(|i| (i % 5) as f32 * 0.1).collect();
    let mut c = vec![0f32; m * n];
    let mut run = || {
        // SAFETY: the pointers and strides describe the three row-major buffers above, which outlive the call.
        unsafe {
            gemm::gemm(
                m, n, k, c.as_mut_ptr(), 1, n as isize, false, a.as_ptr(), 1, k as isize, b.as_ptr(), 1, n as isize,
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
    println!("{label:<28} {m:>5}x{k:<5}x{n:>5}  {:>8.3} ms  {:>6.1} GFLOP/s", secs * 1e3, 2.0 * (m * k * n) as f64 / secs / 1e9);
}

fn main() {
    println!("gemm kernels: {}", if cfg!(feature = "v4") { "x86-v4 (AVX-512 when the CPU has it)" } else { "default (AVX2)" });
    time_gemm("DQN hidden forward", 64, 2048, 256, 300);
    time_gemm("DQN hidden weight grad", 256, 64, 2048, 300);
    time_gemm("DQN hidden input grad", 64, 256, 2048, 300);
    time_gemm("SAC 256x256 layer, batch 256", 256, 256, 256, 300);
    time_gemm("Nature CNN fc, 1024 samples", 1024, 3136, 512, 10);
}
