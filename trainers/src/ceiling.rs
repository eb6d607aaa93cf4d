//! The machine's measured matrix-product ceiling: the best f32 rate of the `gemm` kernels fame's written-out
//! updates run on, timed on this machine, so that an update's rate is reported as a share of what the
//! kernels do here rather than of a nominal peak (an assumed clock x lanes x FMA units, which on an AMD
//! EPYC Zen 5 reads above 100%). The updates run one single-threaded `gemm` per update thread (a batch's
//! halves side by side), so the ceiling of `t` threads is `t` such products run at once, each on its own
//! operands.

use std::time::Instant;

use crate::linalg::{matmul, View};

/// A product's shape: `(m x k) . (k x n)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Shape {
    pub m: usize,
    pub k: usize,
    pub n: usize,
}

impl Shape {
    pub fn square(size: usize) -> Shape {
        Shape { m: size, k: size, n: size }
    }

    fn flops(&self) -> f64 {
        2.0 * (self.m * self.k * self.n) as f64
    }
}

/// A measured rate: the best GFLOP/s of products of `shapes` (each once per round), on `threads` threads.
#[derive(Clone, Debug)]
pub struct Ceiling {
    pub shapes: Vec<Shape>,
    pub threads: usize,
    pub gflops: f64,
}

impl Ceiling {
    /// The ceiling of `threads` (1 or 2) update threads at large square products (1024): the kernel's best.
    pub fn square(threads: usize) -> Ceiling {
        Ceiling::measure(&[Shape::square(1024)], threads, 0.5)
    }

    /// Times rounds of the products of `shapes` on `threads` threads (each its own operands) for at least
    /// `seconds`, and keeps the best round's rate.
    pub fn measure(shapes: &[Shape], threads: usize, seconds: f64) -> Ceiling {
        let threads = threads.clamp(1, 2);
        let mut operands: Vec<Vec<(Vec<f32>, Vec<f32>, Vec<f32>)>> = (0..threads)
            .map(|t| {
                let mut rng = crate::rng::Rng::new(t as u64 + 1);
                let mut fill = |len: usize| (0..len).map(|_| rng.normal() as f32).collect::<Vec<f32>>();
                shapes.iter().map(|s| (fill(s.m * s.k), fill(s.k * s.n), vec![0.0f32; s.m * s.n])).collect()
            })
            .collect();
        let flops: f64 = shapes.iter().map(Shape::flops).sum::<f64>() * threads as f64;
        let round = |ops: &mut Vec<(Vec<f32>, Vec<f32>, Vec<f32>)>| {
            for (s, (a, b, c)) in shapes.iter().zip(ops.iter_mut()) {
                matmul(c, View::rows(a, s.m, s.k), View::rows(b, s.k, s.n), false);
            }
        };
        let (mut best, start) = (f64::INFINITY, Instant::now());
        // A round of small shapes repeats them until it is long enough to time.
        let repeats = (1e8 / flops).ceil().max(1.0) as usize;
        while start.elapsed().as_secs_f64() < seconds || best == f64::INFINITY {
            let t = Instant::now();
            if let [first, second] = &mut operands[..] {
                crate::linalg::join(true, || (0..repeats).for_each(|_| round(first)), || (0..repeats).for_each(|_| round(second)));
            } else {
                (0..repeats).for_each(|_| round(&mut operands[0]));
            }
            best = best.min(t.elapsed().as_secs_f64() / repeats as f64);
        }
        Ceiling { shapes: shapes.to_vec(), threads, gflops: flops / best / 1e9 }
    }

    /// `gflops` as a share of this ceiling, with what it is: `"62.1% of the measured ceiling (171.3 GFLOP/s:
    /// gemm f32 1024x1024x1024 on 1 thread)"`.
    pub fn share(&self, gflops: f64) -> String {
        let shapes: Vec<String> = self.shapes.iter().map(|s| format!("{}x{}x{}", s.m, s.k, s.n)).collect();
        let threads = if self.threads == 1 { "1 thread".to_string() } else { format!("{} threads", self.threads) };
        format!("{:.1}% of the measured ceiling ({:.1} GFLOP/s: gemm f32 {} on {threads})", 100.0 * gflops / self.gflops, self.gflops, shapes.join(", "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ceiling_is_a_positive_rate_and_shares_are_of_it() {
        let c = Ceiling::measure(&[Shape { m: 64, k: 48, n: 32 }], 1, 0.01);
        assert!(c.gflops > 0.1 && c.gflops.is_finite(), "{c:?}");
        let half = c.share(c.gflops / 2.0);
        assert!(half.starts_with("50.0% of the measured ceiling") && half.contains("64x48x32 on 1 thread"), "{half}");
    }
}
