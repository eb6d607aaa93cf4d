//! Plain maths the learners share: the index of the largest value (greedy actions), and the BC term's KL
//! between softmax policies (DQN's over Q-values / tau, PPO's over logits), as a tensor and written out
//! with its gradient.

use candle_core::{Result, Tensor};

/// `mean_s KL(softmax(teacher / tau) || softmax(student / tau))` over the rows of two `(n, A)` tensors.
pub fn softmax_kl(teacher: &Tensor, student: &Tensor, tau: f32) -> Result<Tensor> {
    let log_p = candle_nn::ops::log_softmax(&(teacher / tau as f64)?, 1)?;
    let log_q = candle_nn::ops::log_softmax(&(student / tau as f64)?, 1)?;
    (log_p.exp()? * (log_p - log_q)?)?.sum(1)?.mean_all()
}

/// [`softmax_kl`] on plain rows (teacher and student Q-values `(n, A)`), adding `weight` times its
/// gradient with respect to the student, `(softmax(q / tau) - softmax(teacher / tau)) / (tau n)`, into `d_q`.
pub fn softmax_kl_and_grad(teacher: &[f32], q: &[f32], actions: usize, tau: f32, weight: f32, d_q: &mut [f32]) -> f32 {
    let n = q.len() / actions;
    let mut total = 0.0f64;
    for k in 0..n {
        let (t, s) = (&teacher[k * actions..(k + 1) * actions], &q[k * actions..(k + 1) * actions]);
        let (lse_t, lse_s) = (log_sum_exp(t, tau), log_sum_exp(s, tau));
        for j in 0..actions {
            let log_p = (t[j] / tau) as f64 - lse_t;
            let log_q = (s[j] / tau) as f64 - lse_s;
            let p = log_p.exp();
            total += p * (log_p - log_q);
            d_q[k * actions + j] += weight * ((log_q.exp() - p) / (tau as f64 * n as f64)) as f32;
        }
    }
    (total / n as f64) as f32
}

fn log_sum_exp(row: &[f32], tau: f32) -> f64 {
    let max = row.iter().map(|&x| (x / tau) as f64).fold(f64::NEG_INFINITY, f64::max);
    max + row.iter().map(|&x| ((x / tau) as f64 - max).exp()).sum::<f64>().ln()
}

pub(crate) fn argmax(q: &[f32]) -> usize {
    let mut best = 0;
    for (i, &x) in q.iter().enumerate() {
        if x > q[best] {
            best = i;
        }
    }
    best
}
