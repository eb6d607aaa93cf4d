//! SAC maths on hand-computed cases: the squashed-Gaussian log-probability (stable vs naive form, f64 and
//! tensor), the log-std bounds, TD targets (terminated vs truncated), the actor / critic / temperature
//! losses on bias-only networks, the direction of the first temperature step, the Polyak update, the
//! orthogonal initialisation, determinism, the schedule, save/load and re-initialisation, and a small
//! learning check on a one-step toy task.

use candle_core::{Device, Tensor};
use fame_trainers::NamedParam;
use fame_trainers::layer::orthogonal;
use fame_trainers::rng::Rng;
use fame_trainers::sac::{
    bounded_log_std, polyak_update, sac_td_targets, squashed_gaussian_log_prob,
    squashed_gaussian_log_prob_f64, tanh_log_det_jacobian,
};
use fame_trainers::{Sac, SacConfig, SacTransition};

const LN_2PI_HALF: f64 = 0.918_938_533_204_672_7;

/// `log N(u; m, e^ls) - ln(1 - tanh(u)^2)`, written out naively.
fn naive_term(m: f64, ls: f64, u: f64) -> f64 {
    let s = ls.exp();
    -(u - m).powi(2) / (2.0 * s * s) - s.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln() - (1.0 - u.tanh().powi(2)).ln()
}

fn small_cfg() -> SacConfig {
    SacConfig { hidden: 16, batch_size: 8, replay_capacity: 1000, learning_starts: 20, ..SacConfig::paper() }
}

fn get<'a>(p: &'a [NamedParam], name: &str) -> &'a NamedParam {
    p.iter().find(|x| x.name == name).unwrap_or_else(|| panic!("no parameter {name}"))
}

/// Zero weights and biases everywhere except the given biases.
fn bias_only(sac: &Sac, biases: &[(&str, &[f32])]) -> Vec<NamedParam> {
    let mut p = sac.parameters().unwrap();
    for x in p.iter_mut() {
        if x.name == "log_alpha" {
            continue;
        }
        x.data.iter_mut().for_each(|v| *v = 0.0);
        if let Some((_, b)) = biases.iter().find(|(n, _)| *n == x.name) {
            x.data.copy_from_slice(b);
        }
    }
    p
}

#[test]
fn tanh_jacobian_stable_form_equals_naive_and_stays_finite() {
    for k in -60..=60 {
        let u = k as f64 * 0.1; // -6 .. 6
        let naive = (1.0 - u.tanh().powi(2)).ln();
        let stable = tanh_log_det_jacobian(u);
        assert!((naive - stable).abs() < 1e-9 * (1.0 + naive.abs()), "u={u}: naive {naive} stable {stable}");
    }
    // Far out the naive form loses everything (1 - tanh^2 rounds to 0); the stable one is 2 ln 2 - 2|u|.
    for u in [20.0f64, -20.0, 50.0] {
        let s = tanh_log_det_jacobian(u);
        let want = 2.0 * std::f64::consts::LN_2 - 2.0 * u.abs();
        assert!((s - want).abs() < 1e-9, "u={u}: {s} vs {want}");
    }
}

#[test]
fn squashed_log_prob_matches_hand_computed_value() {
    let mean = [0.1, -0.2, 0.0];
    let log_std = [-0.5, 0.3, -5.0];
    let u = [0.4, -1.0, 0.01];
    // By hand, dimension by dimension:
    //   z = (u - m) / sigma; term = -z^2/2 - ln sigma - ln(2 pi)/2 - ln(1 - tanh(u)^2)
    let mut want = 0.0;
    for i in 0..3 {
        let sigma = f64::exp(log_std[i]);
        let z = (u[i] - mean[i]) / sigma;
        want += -0.5 * z * z - log_std[i] - LN_2PI_HALF - (1.0 - f64::tanh(u[i]).powi(2)).ln();
    }
    let got = squashed_gaussian_log_prob_f64(&mean, &log_std, &u);
    assert!((got - want).abs() < 1e-12, "{got} vs {want}");
    // A fixed number: dimension 0 alone. z = 0.3 / e^-0.5 = 0.494616..., tanh(0.4) = 0.379949...
    let d0 = squashed_gaussian_log_prob_f64(&mean[..1], &log_std[..1], &u[..1]);
    let z: f64 = 0.3 / 0.606_530_659_712_633_4;
    let t: f64 = 0.379_948_962_255_224_9;
    let d0_hand = -0.5 * z * z + 0.5 - LN_2PI_HALF - (1.0 - t * t).ln();
    assert!((d0 - d0_hand).abs() < 1e-12, "{d0} vs {d0_hand}");
    assert!((d0 - naive_term(0.1, -0.5, 0.4)).abs() < 1e-12);

    // The tensor form the learner uses, on two rows.
    let dev = Device::Cpu;
    let rows_m = [0.1f32, -0.2, 0.0, 0.7, 1.5, -2.0];
    let rows_ls = [-0.5f32, 0.3, -5.0, 1.0, -1.0, 0.0];
    let rows_u = [0.4f32, -1.0, 0.01, 3.0, 6.0, -7.5];
    let t = |d: &[f32]| Tensor::from_slice(d, (2, 3), &dev).unwrap();
    let lp: Vec<f32> = squashed_gaussian_log_prob(&t(&rows_m), &t(&rows_ls), &t(&rows_u)).unwrap().to_vec1().unwrap();
    for r in 0..2 {
        let f = |d: &[f32]| d[r * 3..r * 3 + 3].iter().map(|&x| x as f64).collect::<Vec<f64>>();
        let want = squashed_gaussian_log_prob_f64(&f(&rows_m), &f(&rows_ls), &f(&rows_u));
        let naive: f64 = (0..3).map(|i| naive_term(f(&rows_m)[i], f(&rows_ls)[i], f(&rows_u)[i])).sum();
        assert!((want - naive).abs() < 1e-8 * (1.0 + naive.abs()), "row {r}: f64 {want} naive {naive}");
        assert!(((lp[r] as f64) - want).abs() < 1e-4 * (1.0 + want.abs()), "row {r}: tensor {} vs {want}", lp[r]);
    }
}

#[test]
fn log_std_is_bounded_for_extreme_pre_activations() {
    assert_eq!(bounded_log_std(1e6, -5.0, 2.0), 2.0);
    assert_eq!(bounded_log_std(-1e6, -5.0, 2.0), -5.0);
    assert!((bounded_log_std(0.0, -5.0, 2.0) - -1.5).abs() < 1e-15);
    // Through the network: bias-only actor with huge log-std pre-activations.
    let mut sac = Sac::new(small_cfg(), 3, 2, 1).unwrap();
    let p = bias_only(&sac, &[("actor.fc_mean.bias", &[0.25, -3.0]), ("actor.fc_logstd.bias", &[1e4, -1e4])]);
    sac.load_parameters(&p).unwrap();
    let (mean, std) = sac.policy(&[0.3, -0.1, 2.0]).unwrap();
    assert_eq!(mean, vec![0.25, -3.0]);
    assert!((std[0] - 2f32.exp()).abs() < 1e-5 && (std[1] - (-5f32).exp()).abs() < 1e-8, "{std:?}");
    let det = sac.deterministic_action(&[0.3, -0.1, 2.0]).unwrap();
    assert!((det[0] - 0.25f32.tanh()).abs() < 1e-7 && (det[1] - (-3f32).tanh()).abs() < 1e-7);
    // Huge random weights: every std stays in [e^-5, e^2].
    let mut p = sac.parameters().unwrap();
    let mut rng = Rng::new(5);
    for x in p.iter_mut().filter(|x| x.name.starts_with("actor.")) {
        x.data.iter_mut().for_each(|v| *v = (rng.normal() * 1000.0) as f32);
    }
    sac.load_parameters(&p).unwrap();
    for k in 0..20 {
        let o = [k as f32, -(k as f32) * 3.0, 0.5];
        let (_, std) = sac.policy(&o).unwrap();
        for s in std {
            assert!(s >= (-5f32).exp() * 0.9999 && s <= 2f32.exp() * 1.0001, "std {s}");
        }
        for a in sac.sample_action(&o).unwrap() {
            assert!((-1.0..=1.0).contains(&a));
        }
    }
}

#[test]
fn td_targets_hand_computed_terminated_stops_truncated_bootstraps() {
    let rewards = [1.0, 0.5, -1.0];
    // Second: terminated. Third: cut by a time limit (truncated), stored as not terminated.
    let terminated = [false, true, false];
    let q1 = [2.0, 5.0, -3.0];
    let q2 = [1.5, 7.0, -2.0];
    let logp = [0.2, -1.0, -0.5];
    let mut out = [0.0; 3];
    sac_td_targets(&rewards, &terminated, &q1, &q2, &logp, 0.1, 0.9, &mut out);
    // 1 + 0.9 (1.5 - 0.02) = 2.332; 0.5; -1 + 0.9 (-3 + 0.05) = -3.655
    let want = [2.332, 0.5, -3.655];
    for (o, w) in out.iter().zip(want) {
        assert!((o - w).abs() < 1e-6, "{out:?} vs {want:?}");
    }
}

/// Bias-only learner: mean = (0.3, -0.4), log-std pre-activations (0, 1), Q1 = 0.7, Q2 = 0.4 everywhere.
fn bias_only_learner(cfg: SacConfig) -> Sac {
    let mut sac = Sac::new(cfg, 3, 2, 11).unwrap();
    let p = bias_only(
        &sac,
        &[
            ("actor.fc_mean.bias", &[0.3, -0.4]),
            ("actor.fc_logstd.bias", &[0.0, 1.0]),
            ("q1.fc3.bias", &[0.7]),
            ("q2.fc3.bias", &[0.4]),
        ],
    );
    sac.load_parameters(&p).unwrap();
    sac
}

const M: [f64; 2] = [0.3, -0.4];
fn ls() -> [f64; 2] {
    [bounded_log_std(0.0, -5.0, 2.0), bounded_log_std(1.0, -5.0, 2.0)]
}
/// log pi of the action made from noise `eps` by the bias-only actor, by hand.
fn hand_log_prob(eps: &[f32]) -> f64 {
    let ls = ls();
    (0..2).map(|i| naive_term(M[i], ls[i], M[i] + ls[i].exp() * eps[i] as f64)).sum()
}

/// Observations, actions, next observations, rewards, terminated flags of three transitions.
type Batch = (Vec<[f32; 3]>, Vec<[f32; 2]>, Vec<[f32; 3]>, [f32; 3], [bool; 3]);

fn batch_data() -> Batch {
    (
        vec![[0.1, 0.2, 0.3], [-1.0, 0.5, 2.0], [0.0, 0.0, 1.0]],
        vec![[0.5, -0.5], [0.9, 0.1], [-0.2, -0.99]],
        vec![[0.2, 0.2, 0.2], [1.0, -1.0, 0.0], [3.0, 1.0, -1.0]],
        [1.0, -0.5, 0.25],
        [false, true, false],
    )
}

#[test]
fn learner_targets_and_losses_on_bias_only_networks() {
    let mut sac = bias_only_learner(small_cfg());
    let (obs, act, next, rew, term) = batch_data();
    let batch: Vec<SacTransition> = (0..3)
        .map(|k| SacTransition { obs: &obs[k], action: &act[k], reward: rew[k], next_obs: &next[k], terminated: term[k] })
        .collect();
    let eps_next = [0.5f32, -1.2, 0.0, 2.0, -0.3, 0.8];
    let eps_cur = [1.1f32, 0.4, -0.7, -0.1, 0.0, 1.9];
    let alpha = 0.1f64;
    let (gamma, h) = (0.99f64, -2.0f64);
    let y: Vec<f64> = (0..3)
        .map(|k| {
            let lp = hand_log_prob(&eps_next[2 * k..2 * k + 2]);
            rew[k] as f64 + if term[k] { 0.0 } else { gamma * (0.4 - alpha * lp) }
        })
        .collect();
    let got = sac.targets_on(&batch, &eps_next).unwrap();
    for k in 0..3 {
        assert!((got[k] as f64 - y[k]).abs() < 1e-5, "target {k}: {} vs {}", got[k], y[k]);
    }
    let l = sac.losses_on(&batch, &eps_next, &eps_cur).unwrap();
    let critic: f64 = y.iter().map(|y| (0.7 - y).powi(2)).sum::<f64>() / 3.0 + y.iter().map(|y| (0.4 - y).powi(2)).sum::<f64>() / 3.0;
    let lps: Vec<f64> = (0..3).map(|k| hand_log_prob(&eps_cur[2 * k..2 * k + 2])).collect();
    let mean_lp = lps.iter().sum::<f64>() / 3.0;
    let actor: f64 = lps.iter().map(|lp| alpha * lp - 0.4).sum::<f64>() / 3.0;
    let alpha_loss = -(alpha.ln()) * (mean_lp + h);
    assert!((l.alpha as f64 - alpha).abs() < 1e-7);
    assert!((l.critic as f64 - critic).abs() < 1e-5 * (1.0 + critic), "critic {} vs {critic}", l.critic);
    assert!((l.actor as f64 - actor).abs() < 1e-5, "actor {} vs {actor}", l.actor);
    assert!((l.log_prob as f64 - mean_lp).abs() < 1e-5, "log pi {} vs {mean_lp}", l.log_prob);
    assert!((l.q - 0.4).abs() < 1e-7, "q {}", l.q);
    assert!((l.alpha_loss as f64 - alpha_loss).abs() < 1e-5, "alpha loss {} vs {alpha_loss}", l.alpha_loss);
    // losses_on changes nothing.
    assert_eq!(sac.updates(), 0);
}

#[test]
fn first_temperature_step_follows_the_entropy_gap() {
    let cfg = SacConfig { alpha_lr: 1e-3, ..small_cfg() };
    let mut sac = bias_only_learner(cfg);
    let (obs, act, next, rew, term) = batch_data();
    let batch: Vec<SacTransition> = (0..3)
        .map(|k| SacTransition { obs: &obs[k], action: &act[k], reward: rew[k], next_obs: &next[k], terminated: term[k] })
        .collect();
    let before = get(&sac.parameters().unwrap(), "log_alpha").data[0];
    let l = sac.update_on(&batch).unwrap();
    let after = get(&sac.parameters().unwrap(), "log_alpha").data[0];
    let gap = l.log_prob as f64 + sac.target_entropy();
    assert!(gap.abs() > 0.05, "test needs a clear entropy gap, got {gap}");
    // d loss / d log_alpha = -(log pi + H): Adam's first step moves log_alpha by lr * sign(log pi + H).
    let want = 1e-3 * gap.signum();
    assert!(((after - before) as f64 - want).abs() < 2e-6, "log_alpha moved {} want {want}", after - before);
    assert_eq!(sac.updates(), 1);
}

#[test]
fn polyak_update_is_exact() {
    let mut t = vec![1.0f32, -2.0, 0.5];
    polyak_update(&mut t, &[3.0, 0.0, 0.5], 0.25);
    assert_eq!(t, vec![0.25 * 3.0 + 0.75 * 1.0, 0.75 * -2.0, 0.5]);

    let mut sac = Sac::new(small_cfg(), 3, 2, 4).unwrap();
    let tau = sac.config().tau;
    let online = |s: &Sac| s.parameters().unwrap();
    let t0 = sac.target_parameters().unwrap();
    for x in &t0 {
        let name = x.name.replace("_target", "");
        assert_eq!(x.data, get(&online(&sac), &name).data, "targets start as copies ({name})");
    }
    let (obs, act, next, rew, term) = batch_data();
    let batch: Vec<SacTransition> = (0..3)
        .map(|k| SacTransition { obs: &obs[k], action: &act[k], reward: rew[k], next_obs: &next[k], terminated: term[k] })
        .collect();
    sac.update_on(&batch).unwrap();
    let check = |old: &[NamedParam], s: &Sac| {
        let on = online(s);
        let new = s.target_parameters().unwrap();
        let mut changed = false;
        for (n, o) in new.iter().zip(old) {
            let src = get(&on, &n.name.replace("_target", ""));
            for i in 0..n.data.len() {
                let want = tau * src.data[i] + (1.0 - tau) * o.data[i];
                assert_eq!(n.data[i].to_bits(), want.to_bits(), "{} [{i}]", n.name);
                changed |= n.data[i] != o.data[i];
            }
        }
        assert!(changed, "the update moved nothing");
    };
    // The update's own soft update used the critics after their step.
    check(&t0, &sac);
    let t1 = sac.target_parameters().unwrap();
    sac.soft_update_targets().unwrap();
    check(&t1, &sac);
}

fn max_gram_error(w: &[f32], rows: usize, cols: usize, gain: f64) -> f64 {
    // rows <= cols: W W^T; else W^T W.
    let (n, len) = if rows <= cols { (rows, cols) } else { (cols, rows) };
    let at = |i: usize, k: usize| if rows <= cols { w[i * cols + k] as f64 } else { w[k * cols + i] as f64 };
    let mut err: f64 = 0.0;
    for i in 0..n {
        for j in 0..n {
            let d: f64 = (0..len).map(|k| at(i, k) * at(j, k)).sum();
            let want = if i == j { gain * gain } else { 0.0 };
            err = err.max((d - want).abs());
        }
    }
    err
}

#[test]
fn orthogonal_init_is_orthogonal_and_seeded() {
    // (70, 300) and (300, 70): blocks of 32 vectors and a part-block (`linalg::orthonormalise`).
    for (r, c) in [(4, 256), (256, 256), (256, 39), (1, 256), (256, 43), (70, 300), (300, 70)] {
        let w = orthogonal(r, c, 1.0, &mut Rng::new(3));
        assert_eq!(w.len(), r * c);
        let e = max_gram_error(&w, r, c, 1.0);
        assert!(e < 1e-5, "({r}, {c}): max |W W^T - I| = {e}");
    }
    let w = orthogonal(8, 16, 2.0, &mut Rng::new(3));
    assert!(max_gram_error(&w, 8, 16, 2.0) < 1e-5);
    assert_eq!(orthogonal(5, 7, 1.0, &mut Rng::new(9)), orthogonal(5, 7, 1.0, &mut Rng::new(9)));
    assert_ne!(orthogonal(5, 7, 1.0, &mut Rng::new(9)), orthogonal(5, 7, 1.0, &mut Rng::new(10)));

    // The paper networks: every weight orthogonal, every bias zero, alpha 0.1.
    let sac = Sac::new(SacConfig { replay_capacity: 10, ..SacConfig::paper() }, 39, 4, 0).unwrap();
    let p = sac.parameters().unwrap();
    let names: Vec<&str> = p.iter().map(|x| x.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "actor.fc1.weight", "actor.fc1.bias", "actor.fc2.weight", "actor.fc2.bias", "actor.fc_mean.weight",
            "actor.fc_mean.bias", "actor.fc_logstd.weight", "actor.fc_logstd.bias", "q1.fc1.weight", "q1.fc1.bias",
            "q1.fc2.weight", "q1.fc2.bias", "q1.fc3.weight", "q1.fc3.bias", "q2.fc1.weight", "q2.fc1.bias",
            "q2.fc2.weight", "q2.fc2.bias", "q2.fc3.weight", "q2.fc3.bias", "log_alpha"
        ]
    );
    for x in &p {
        if x.name.ends_with(".weight") {
            let e = max_gram_error(&x.data, x.shape[0], x.shape[1], 1.0);
            assert!(e < 1e-5, "{} {:?}: {e}", x.name, x.shape);
        } else if x.name.ends_with(".bias") {
            assert!(x.data.iter().all(|&b| b == 0.0), "{}", x.name);
        }
    }
    assert_eq!(get(&p, "actor.fc1.weight").shape, vec![256, 39]);
    assert_eq!(get(&p, "q1.fc1.weight").shape, vec![256, 43]);
    assert!((get(&p, "log_alpha").data[0] - 0.1f32.ln()).abs() < 1e-7);
    assert!((sac.alpha().unwrap() - 0.1).abs() < 1e-7);
    assert_eq!(sac.target_entropy(), -4.0);
}

fn toy_obs(rng: &mut Rng) -> [f32; 3] {
    [rng.uniform() as f32 * 2.0 - 1.0, rng.uniform() as f32 * 2.0 - 1.0, rng.uniform() as f32]
}

/// Runs `steps` one-step episodes of the toy task (reward `-(a_0 - 0.5 obs_0)^2 - a_1^2`).
fn run_toy(sac: &mut Sac, steps: usize, seed: u64) -> Vec<f32> {
    let mut rng = Rng::new(seed);
    let mut out = Vec::new();
    for _ in 0..steps {
        let o = toy_obs(&mut rng);
        let a = sac.behaviour_action(&o).unwrap();
        out.extend_from_slice(&a);
        let r = -(a[0] - 0.5 * o[0]).powi(2) - a[1].powi(2);
        let next = toy_obs(&mut rng);
        if let Some(l) = sac.observe(&o, &a, r, &next, true).unwrap() {
            out.extend_from_slice(&[l.critic, l.actor, l.alpha_loss]);
        }
    }
    out
}

#[test]
fn deterministic_for_a_seed_and_schedule() {
    let cfg = small_cfg();
    let mut a = Sac::new(cfg.clone(), 3, 2, 7).unwrap();
    let mut b = Sac::new(cfg.clone(), 3, 2, 7).unwrap();
    let c = Sac::new(cfg.clone(), 3, 2, 8).unwrap();
    assert_eq!(a.parameters().unwrap(), b.parameters().unwrap());
    assert_ne!(a.parameters().unwrap(), c.parameters().unwrap());
    let ra = run_toy(&mut a, 60, 1);
    let rb = run_toy(&mut b, 60, 1);
    assert_eq!(ra, rb);
    assert_eq!(a.parameters().unwrap(), b.parameters().unwrap());
    assert_eq!(a.target_parameters().unwrap(), b.target_parameters().unwrap());
    // learning_starts 20 > batch 8: 20 random steps without updates, then one update per step.
    assert_eq!(a.updates(), 60 - 19);
    assert_eq!(a.env_steps(), 60);

    // Schedule in detail: random actions while the buffer holds < learning_starts.
    let mut s = Sac::new(cfg, 3, 2, 2).unwrap();
    let o = [0.1f32, 0.2, 0.3];
    for k in 0..20 {
        assert!(s.random_phase());
        let act = s.behaviour_action(&o).unwrap();
        assert!(act.iter().all(|x| (-1.0..=1.0).contains(x)));
        let upd = s.observe(&o, &act, 0.0, &o, false).unwrap();
        assert_eq!(upd.is_some(), k == 19, "step {k}");
    }
    assert!(!s.random_phase());
    s.clear_replay();
    assert!(s.random_phase() && s.replay().is_empty());
    // Random actions are uniform on [-1, 1]: mean near 0, variance near 1/3.
    let xs: Vec<f32> = (0..4000).flat_map(|_| s.behaviour_action(&o).unwrap()).collect();
    let m = xs.iter().sum::<f32>() / xs.len() as f32;
    let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f32>() / xs.len() as f32;
    assert!(m.abs() < 0.03 && (v - 1.0 / 3.0).abs() < 0.02, "mean {m} var {v}");
}

#[test]
fn save_load_round_trip_and_reinitialize() {
    let cfg = small_cfg();
    let mut a = Sac::new(cfg.clone(), 3, 2, 1).unwrap();
    run_toy(&mut a, 40, 3);
    let pa = a.parameters().unwrap();
    let mut b = Sac::new(cfg.clone(), 3, 2, 2).unwrap();
    b.load_parameters(&pa).unwrap();
    assert_eq!(b.parameters().unwrap(), pa);
    let o = [0.3f32, -0.6, 0.9];
    assert_eq!(a.deterministic_action(&o).unwrap(), b.deterministic_action(&o).unwrap());
    assert_eq!(a.policy(&o).unwrap(), b.policy(&o).unwrap());
    // Loading copies the critics into the targets.
    for x in b.target_parameters().unwrap() {
        assert_eq!(x.data, get(&pa, &x.name.replace("_target", "")).data);
    }
    // A missing or misshapen parameter is refused, and nothing changes.
    let missing: Vec<NamedParam> = pa.iter().filter(|p| p.name != "q2.fc3.bias").cloned().collect();
    let mut c = Sac::new(cfg.clone(), 3, 2, 5).unwrap();
    let pc = c.parameters().unwrap();
    assert!(c.load_parameters(&missing).unwrap_err().contains("q2.fc3.bias"));
    assert_eq!(c.parameters().unwrap(), pc);
    // Actor only.
    c.load_actor_parameters(&pa).unwrap();
    let now = c.parameters().unwrap();
    for x in &now {
        let want = if x.name.starts_with("actor.") { get(&pa, &x.name) } else { get(&pc, &x.name) };
        assert_eq!(&x.data, &want.data, "{}", x.name);
    }
    // Re-initialisation gives the weights `new` draws with that seed, alpha reset.
    a.reinitialize(9).unwrap();
    assert_eq!(a.parameters().unwrap(), Sac::new(cfg, 3, 2, 9).unwrap().parameters().unwrap());
    assert!((a.alpha().unwrap() - 0.1).abs() < 1e-7);
    a.reset_optimizers().unwrap();
}

/// Learning check on the one-step toy task: the deterministic action moves to `(0.5 obs_0, 0)`.
#[test]
fn learns_a_one_step_toy_task() {
    let cfg = SacConfig {
        hidden: 64,
        batch_size: 64,
        replay_capacity: 10_000,
        learning_starts: 256,
        actor_lr: 1e-3,
        critic_lr: 1e-3,
        alpha_lr: 1e-3,
        initial_alpha: 0.01,
        ..SacConfig::paper()
    };
    let mut sac = Sac::new(cfg, 3, 2, 0).unwrap();
    let before = eval_toy(&sac);
    run_toy(&mut sac, 2500, 42);
    let after = eval_toy(&sac);
    assert!(after < 0.01 && after < before * 0.2, "toy mean squared error {before} -> {after}");
}

fn eval_toy(sac: &Sac) -> f32 {
    let mut rng = Rng::new(999);
    let mut err = 0.0;
    for _ in 0..200 {
        let o = toy_obs(&mut rng);
        let a = sac.deterministic_action(&o).unwrap();
        err += (a[0] - 0.5 * o[0]).powi(2) + a[1].powi(2);
    }
    err / 200.0
}

/// Time of one update of the paper networks (batch 256, obs 39, actions 4): `cargo test --release -p
/// fame-trainers --test sac_maths -- --ignored --nocapture bench_update`.
#[test]
#[ignore]
fn bench_update_paper_size() {
    println!("{}", fame_envs::machine::Machine::this().line());
    for threads in [1, 2] {
        bench_update_with_threads(threads);
    }
}

/// Time of one update of a three-task actor (ProgressiveNet's and CompoNet's, the last column training)
/// beside the plain actor's, at the paper's networks and at hidden 32, through the written-out passes and
/// through candle's autograd: `cargo test --release -p fame-trainers --test sac_maths -- --ignored
/// --nocapture bench_update_columns`.
#[test]
#[ignore]
fn bench_update_columns() {
    use fame_trainers::columns::Composition;
    println!("{}", fame_envs::machine::Machine::this().line());
    for hidden in [256, 32] {
        for (columns, composition, name) in [(1, Composition::Progressive, "plain"), (3, Composition::Progressive, "ProgressiveNet"), (3, Composition::CompoNet, "CompoNet")] {
            for autograd in [false, true] {
                let cfg = SacConfig { hidden, columns, composition, replay_capacity: 2_000, learning_starts: 256, ..SacConfig::paper() };
                let mut sac = Sac::new(cfg, 39, 4, 0).unwrap();
                sac.set_update_threads(1);
                sac.set_autograd(autograd);
                let ms = time_updates(&mut sac, if hidden == 32 { 400 } else { 100 });
                let how = if autograd { "candle autograd" } else { "written out" };
                println!("SAC update, hidden {hidden}, {name} of {columns} columns, 1 update thread, {how}: {ms:.3} ms per update");
            }
        }
    }
}

/// Fills the replay with random steps, then times `n` updates; milliseconds per update.
fn time_updates(sac: &mut Sac, n: usize) -> f64 {
    let mut rng = Rng::new(1);
    let mut o: Vec<f32> = (0..39).map(|_| rng.normal() as f32).collect();
    for _ in 0..300 {
        let a = sac.behaviour_action(&o).unwrap();
        let next: Vec<f32> = (0..39).map(|_| rng.normal() as f32).collect();
        sac.remember(&o, &a, rng.normal() as f32, &next, false);
        o = next;
    }
    sac.update().unwrap();
    let t = std::time::Instant::now();
    for _ in 0..n {
        sac.update().unwrap();
    }
    t.elapsed().as_secs_f64() * 1e3 / n as f64
}

fn bench_update_with_threads(threads: usize) {
    let cfg = SacConfig { replay_capacity: 2_000, learning_starts: 256, ..SacConfig::paper() };
    let mut sac = Sac::new(cfg, 39, 4, 0).unwrap();
    sac.set_update_threads(threads);
    let mut rng = Rng::new(1);
    let mut o: Vec<f32> = (0..39).map(|_| rng.normal() as f32).collect();
    for _ in 0..300 {
        let a = sac.behaviour_action(&o).unwrap();
        let next: Vec<f32> = (0..39).map(|_| rng.normal() as f32).collect();
        sac.observe(&o, &a, rng.normal() as f32, &next, false).unwrap();
        o = next;
    }
    let n = 200;
    let t = std::time::Instant::now();
    for _ in 0..n {
        sac.update().unwrap();
    }
    let ms = t.elapsed().as_secs_f64() * 1e3 / n as f64;
    let t = std::time::Instant::now();
    for _ in 0..n {
        sac.sample_action(&o).unwrap();
    }
    let act_us = t.elapsed().as_secs_f64() * 1e6 / n as f64;
    // Forward passes of one sample counted, a backward as two: the critic step runs the actor once and the
    // critics 8 times (two targets, two online, their backward), the actor step the actor 3 and the critics 6.
    let (actor, critic) = ((39 * 256 + 256 * 256 + 2 * 4 * 256) as f64, (43 * 256 + 256 * 256 + 256) as f64);
    let gflops = 2.0 * 256.0 * (4.0 * actor + 14.0 * critic) / (ms * 1e-3) / 1e9;
    use fame_trainers::ceiling::{Ceiling, Shape};
    let half = 256usize.div_ceil(threads);
    let shapes = [Shape { m: half, k: 43, n: 256 }, Shape { m: half, k: 256, n: 256 }, Shape { m: 256, k: half, n: 256 }];
    println!(
        "SAC paper update (batch 256, obs 39, act 4), {threads} update thread(s): {ms:.2} ms per update, {gflops:.1} GFLOP/s ({}; {}); sampled action {act_us:.0} us",
        Ceiling::square(threads).share(gflops),
        Ceiling::measure(&shapes, threads, 0.5).share(gflops)
    );
}

#[test]
fn average_baseline_averages_min_q_over_earlier_critics() {
    // Bias-only critics: min(Q1', Q2') = min(0.7, 0.4) = 0.4 now; an earlier task's pair min(0.1, 0.9) = 0.1.
    let mut sac = bias_only_learner(small_cfg());
    let past = bias_only(&sac, &[("q1.fc3.bias", &[0.1]), ("q2.fc3.bias", &[0.9])]);
    sac.set_past_critics(&[past]).unwrap();
    let (obs, act, next, rew, term) = batch_data();
    let batch: Vec<SacTransition> = (0..3)
        .map(|k| SacTransition { obs: &obs[k], action: &act[k], reward: rew[k], next_obs: &next[k], terminated: term[k] })
        .collect();
    let eps_next = [0.5f32, -1.2, 0.0, 2.0, -0.3, 0.8];
    let got = sac.targets_on(&batch, &eps_next).unwrap();
    for k in 0..3 {
        let lp = hand_log_prob(&eps_next[2 * k..2 * k + 2]);
        let want = rew[k] as f64 + if term[k] { 0.0 } else { 0.99 * ((0.4 + 0.1) / 2.0 - 0.1 * lp) };
        assert!((got[k] as f64 - want).abs() < 1e-5, "target {k}: {} vs {want}", got[k]);
    }
    // A stored agent without critics is refused; an empty list restores the plain target.
    let e = sac.set_past_critics(&[sac.actor_parameters().unwrap()]).unwrap_err();
    assert!(e.contains("q1.fc1.weight"), "{e}");
    sac.set_past_critics(&[]).unwrap();
    let plain = sac.targets_on(&batch, &eps_next).unwrap();
    let lp = hand_log_prob(&eps_next[0..2]);
    assert!((plain[0] as f64 - (1.0 + 0.99 * (0.4 - 0.1 * lp))).abs() < 1e-5);
}
