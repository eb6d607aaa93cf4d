//! PPO maths on hand-computed cases: GAE, the clipped surrogate and value losses, the categorical entropy,
//! grad-norm clipping, the Nature CNN (shapes, parameter count, patch path against candle's conv2d, values
//! and gradients), seeding, sampling, the update and checkpoints.

use candle_core::{Device, Tensor, Var};
use fame_envs::ObsRef;
use fame_trainers::ppo::{
    categorical_entropy, clip_grad_norm, clipped_surrogate_loss, clipped_value_loss, gae, normalize_advantages, ppo_loss,
    Composition, LossCoefs, PolicyNet,
};
use fame_trainers::rng::Rng;
use fame_trainers::{Ppo, PpoConfig, PpoNetwork};

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

fn assert_all_close(got: &[f32], want: &[f64], tol: f64) {
    assert_eq!(got.len(), want.len());
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        assert!(close(g as f64, w, tol), "[{i}]: {g} vs {w} (all: {got:?} vs {want:?})");
    }
}

fn t1(x: &[f32]) -> Tensor {
    Tensor::from_slice(x, x.len(), &Device::Cpu).unwrap()
}

fn scalar(t: &Tensor) -> f64 {
    t.to_scalar::<f32>().unwrap() as f64
}

#[test]
fn gae_matches_a_hand_computed_trajectory_with_an_episode_end_and_a_bootstrap() {
    // Env 0: observation 3 starts a new episode (step 2 ended one); the rollout ends mid-episode and
    // bootstraps from V = 0.6. Env 1: the observation after the rollout starts a new episode (no bootstrap
    // from its value 10). gamma 0.9, lambda 0.8, so gamma lambda = 0.72.
    //   env 0: d4 = -1 + .9*.6 - .3 = -.76                      A4 = -.76
    //          d3 = 1 + .9*.3 - .4 = .87                        A3 = .87 + .72*(-.76) = .3228
    //          d2 = 2 - .2 = 1.8 (next obs starts an episode)   A2 = 1.8
    //          d1 = 0 + .9*.2 - 1 = -.82                        A1 = -.82 + .72*1.8 = .476
    //          d0 = 1 + .9*1 - .5 = 1.4                         A0 = 1.4 + .72*.476 = 1.74272
    //   env 1: d4 = 1 - .5 = .5; d3..d0 = .45 - .5 = -.05        A = .5, .31, .1732, .074704, .00378688
    let r0 = [1.0, 0.0, 2.0, 1.0, -1.0];
    let v0 = [0.5, 1.0, 0.2, 0.4, 0.3];
    let s0 = [false, false, false, true, false];
    let want0 = [1.74272, 0.476, 1.8, 0.3228, -0.76];
    let adv = gae(&r0, &v0, &s0, &[0.6], &[false], 0.9, 0.8);
    assert_all_close(&adv, &want0, 1e-6);

    let r1 = [0.0, 0.0, 0.0, 0.0, 1.0];
    let want1 = [0.00378688, 0.074704, 0.1732, 0.31, 0.5];
    // Time-major interleaving of the two envs: index t * 2 + e.
    let inter = |a: &[f32], b: &[f32]| -> Vec<f32> { a.iter().zip(b).flat_map(|(&x, &y)| [x, y]).collect() };
    let rewards = inter(&r0, &r1);
    let values = inter(&v0, &[0.5; 5]);
    let starts: Vec<bool> = s0.iter().flat_map(|&s| [s, false]).collect();
    let adv = gae(&rewards, &values, &starts, &[0.6, 10.0], &[false, true], 0.9, 0.8);
    let want: Vec<f64> = want0.iter().zip(&want1).flat_map(|(&x, &y)| [x, y]).collect();
    assert_all_close(&adv, &want, 1e-6);

    // lambda = 1 with no episode end: discounted return plus bootstrap, minus the value.
    let adv = gae(&[1.0, 1.0, 1.0], &[0.0, 0.0, 0.0], &[true, false, false], &[2.0], &[false], 0.5, 1.0);
    assert_all_close(&adv, &[1.0 + 0.5 + 0.25 + 0.125 * 2.0, 1.0 + 0.5 + 0.25 * 2.0, 1.0 + 0.5 * 2.0], 1e-7);
}

#[test]
fn clipped_surrogate_at_hand_chosen_ratios() {
    // clip 0.2; per row max(-A r, -A clip(r, 0.8, 1.2)):
    //   r 1.1 A  2 (inside):          -2.2          grad -A = -2
    //   r 1.5 A  2 (above, clipped):  -2.4          grad 0
    //   r 0.5 A  2 (below, unclipped):-1.0          grad -2
    //   r 1.5 A -1 (above, unclipped): 1.5          grad 1
    //   r 0.5 A -1 (below, clipped):   0.8          grad 0
    //   r 0.9 A -3 (inside):           2.7          grad 3
    let ratios = [1.1f32, 1.5, 0.5, 1.5, 0.5, 0.9];
    let adv = [2.0f32, 2.0, 2.0, -1.0, -1.0, -3.0];
    let per_row = [-2.2, -2.4, -1.0, 1.5, 0.8, 2.7];
    for i in 0..6 {
        let l = clipped_surrogate_loss(&t1(&ratios[i..i + 1]), &t1(&adv[i..i + 1]), 0.2).unwrap();
        assert!(close(scalar(&l), per_row[i], 1e-6), "row {i}: {} vs {}", scalar(&l), per_row[i]);
    }
    let r = Var::from_tensor(&t1(&ratios)).unwrap();
    let l = clipped_surrogate_loss(r.as_tensor(), &t1(&adv), 0.2).unwrap();
    assert!(close(scalar(&l), -0.1, 1e-6), "{}", scalar(&l));
    let g: Vec<f32> = l.backward().unwrap().get(r.as_tensor()).unwrap().to_vec1().unwrap();
    let want: Vec<f64> = [-2.0, 0.0, -2.0, 1.0, 0.0, 3.0].iter().map(|x| x / 6.0).collect();
    assert_all_close(&g, &want, 1e-6);
}

#[test]
fn clipped_value_loss_by_hand() {
    // clip 0.2:  V 1.0 Vo 0.5 R 2.0: (1-2)^2 = 1, clipped V' = 0.7: 1.69 -> 1.69
    //            V 0.6 Vo 0.5 R 0.0: 0.36 both                      -> 0.36
    //            V -1 Vo 0 R -0.5: 0.25, clipped V' = -0.2: 0.09    -> 0.25
    let (v, vo, r) = ([1.0f32, 0.6, -1.0], [0.5f32, 0.5, 0.0], [2.0f32, 0.0, -0.5]);
    let l = clipped_value_loss(&t1(&v), &t1(&vo), &t1(&r), Some(0.2)).unwrap();
    assert!(close(scalar(&l), 0.5 * 2.3 / 3.0, 1e-6), "{}", scalar(&l));
    let l = clipped_value_loss(&t1(&v), &t1(&vo), &t1(&r), None).unwrap();
    assert!(close(scalar(&l), 0.5 * 1.61 / 3.0, 1e-6), "{}", scalar(&l));
    // The gradient of the clipped row 0 reaches V only through the unclipped branch: 0 here.
    let var = Var::from_tensor(&t1(&v)).unwrap();
    let l = clipped_value_loss(var.as_tensor(), &t1(&vo), &t1(&r), Some(0.2)).unwrap();
    let g: Vec<f32> = l.backward().unwrap().get(var.as_tensor()).unwrap().to_vec1().unwrap();
    // row 1: tie of both branches, d/dV 0.5 (V - R)^2 / 3 = 0.6 / 3; row 2: (V - R) / 3 = -0.5 / 3.
    assert_all_close(&g, &[0.0, 0.2, -0.5 / 3.0], 1e-6);
}

#[test]
fn categorical_entropy_matches_the_closed_form() {
    let logits = [0.0f32, 0.0, 0.0, 0.0, 1f32.ln(), 2f32.ln(), 3f32.ln(), 4f32.ln(), 1000.0, 0.0, 0.0, -1000.0];
    let h: Vec<f32> = categorical_entropy(&Tensor::from_slice(&logits, (3, 4), &Device::Cpu).unwrap()).unwrap().to_vec1().unwrap();
    let p = [0.1f64, 0.2, 0.3, 0.4];
    let h1 = -p.iter().map(|p| p * p.ln()).sum::<f64>();
    assert_all_close(&h, &[4f64.ln(), h1, 0.0], 1e-6);
}

#[test]
fn ppo_loss_combines_its_parts() {
    // Logits (0, ln 3) -> pi = (1/4, 3/4). Old log-probs chosen so the ratios are 1.5, 0.5, 1.05.
    let lg = [0.0f32, 3f32.ln()];
    let logits = Tensor::from_slice(&[lg, lg, lg].concat(), (3, 2), &Device::Cpu).unwrap();
    let actions = Tensor::from_slice(&[1u32, 0, 1], 3, &Device::Cpu).unwrap();
    let new_lp = [0.75f64.ln(), 0.25f64.ln(), 0.75f64.ln()];
    let ratios = [1.5f64, 0.5, 1.05];
    let old: Vec<f32> = new_lp.iter().zip(&ratios).map(|(l, r)| (l - r.ln()) as f32).collect();
    let adv = [1.0f32, 1.0, -2.0];
    let (v, vo, ret) = ([0.0f32, 1.0, 2.0], [0.0f32, 1.0, 1.0], [1.0f32, 1.0, 1.0]);
    let coefs = LossCoefs { clip_coef: 0.2, value_clip: Some(0.2), ent_coef: 0.01, vf_coef: 0.5 };
    let l = ppo_loss(&logits, &t1(&v), &actions, &t1(&old), &t1(&adv), &t1(&ret), &t1(&vo), &coefs).unwrap();
    // policy: rows -1.2 (clipped), -0.5 (below, A > 0: unclipped), 2.1 (inside) -> mean 0.4/3.
    let pg = (-1.2 - 0.5 + 2.1) / 3.0;
    // value: rows 1 (V 0 Vo 0: 1 either way), 0, max(1, (1.2 - 1)^2) = 1 -> 0.5 * 2/3.
    let vl = 0.5 * 2.0 / 3.0;
    let h = -(0.25f64 * 0.25f64.ln() + 0.75 * 0.75f64.ln());
    assert!(close(scalar(&l.policy), pg, 1e-5), "{} vs {pg}", scalar(&l.policy));
    assert!(close(scalar(&l.value), vl, 1e-6));
    assert!(close(scalar(&l.entropy), h, 1e-6));
    assert!(close(scalar(&l.total), pg - 0.01 * h + 0.5 * vl, 1e-5));
    let kl = ratios.iter().map(|r| (r - 1.0) - r.ln()).sum::<f64>() / 3.0;
    assert!(close(l.approx_kl as f64, kl, 1e-5), "{} vs {kl}", l.approx_kl);
    assert!(close(l.clip_frac as f64, 2.0 / 3.0, 1e-6));
}

#[test]
fn advantage_normalisation_uses_the_unbiased_std() {
    let mut x = [1.0f32, 2.0, 3.0, 4.0];
    normalize_advantages(&mut x);
    let sd = (5.0f64 / 3.0).sqrt(); // unbiased std of 1..4
    assert_all_close(&x, &[-1.5 / sd, -0.5 / sd, 0.5 / sd, 1.5 / sd], 1e-6);
}

#[test]
fn grad_norm_clipping_scales_to_the_max_norm() {
    let dev = Device::Cpu;
    let a = Var::from_tensor(&Tensor::zeros(3, candle_core::DType::F32, &dev).unwrap()).unwrap();
    let b = Var::from_tensor(&Tensor::zeros(2, candle_core::DType::F32, &dev).unwrap()).unwrap();
    let make = || {
        // loss = a . (1, 2, 2) + b . (0, 4): gradients (1, 2, 2) and (0, 4), global norm 5.
        let l = ((a.as_tensor() * &t1(&[1.0, 2.0, 2.0])).unwrap().sum_all().unwrap()
            + (b.as_tensor() * &t1(&[0.0, 4.0])).unwrap().sum_all().unwrap())
        .unwrap();
        l.backward().unwrap()
    };
    let vars = [a.clone(), b.clone()];
    let mut g = make();
    let norm = clip_grad_norm(&mut g, &vars, 0.5).unwrap();
    assert!(close(norm, 5.0, 1e-7));
    let ga: Vec<f32> = g.get(a.as_tensor()).unwrap().to_vec1().unwrap();
    let gb: Vec<f32> = g.get(b.as_tensor()).unwrap().to_vec1().unwrap();
    let s = 0.5 / (5.0 + 1e-6);
    assert_all_close(&ga, &[s, 2.0 * s, 2.0 * s], 1e-6);
    assert_all_close(&gb, &[0.0, 4.0 * s], 1e-6);
    let new_norm = ga.iter().chain(&gb).map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
    assert!(close(new_norm, 0.5, 1e-6), "{new_norm}");
    // Below the limit: untouched.
    let mut g = make();
    assert!(close(clip_grad_norm(&mut g, &vars, 10.0).unwrap(), 5.0, 1e-7));
    assert_eq!(g.get(b.as_tensor()).unwrap().to_vec1::<f32>().unwrap(), vec![0.0, 4.0]);
}

fn random_bytes(n: usize, seed: u64) -> Vec<u8> {
    let mut r = Rng::new(seed);
    (0..n).map(|_| r.below(256) as u8).collect()
}

#[test]
fn nature_cnn_shapes_parameter_count_and_initialisation() {
    let net = PolicyNet::new(&PpoNetwork::NatureCnn, &[4, 84, 84], 6, &mut Rng::new(1), &Device::Cpu).unwrap();
    let shapes: Vec<(String, Vec<usize>)> = net.parameter_shapes();
    let want: Vec<(&str, Vec<usize>)> = vec![
        ("conv1.weight", vec![32, 4, 8, 8]),
        ("conv1.bias", vec![32]),
        ("conv2.weight", vec![64, 32, 4, 4]),
        ("conv2.bias", vec![64]),
        ("conv3.weight", vec![64, 64, 3, 3]),
        ("conv3.bias", vec![64]),
        ("fc.weight", vec![512, 3136]),
        ("fc.bias", vec![512]),
        ("actor.weight", vec![6, 512]),
        ("actor.bias", vec![6]),
        ("critic.weight", vec![1, 512]),
        ("critic.bias", vec![1]),
    ];
    assert_eq!(shapes, want.iter().map(|(n, s)| (n.to_string(), s.clone())).collect::<Vec<_>>());
    // 32*4*64+32 + 64*32*16+64 + 64*64*9+64 + 512*3136+512 + 6*512+6 + 512+1
    assert_eq!(net.parameter_count(), 1_687_719);
    let n = 3;
    let obs = random_bytes(n * 4 * 84 * 84, 2);
    let (logits, values) = net.forward(ObsRef::U8(&obs), n).unwrap();
    assert_eq!((logits.dims(), values.dims()), ([3, 6].as_slice(), [3].as_slice()));
    // Orthogonal init: actor rows have norm 0.01, the critic row norm 1, fc rows sqrt(2); biases zero.
    let p = net.named_parameters().unwrap();
    let row_norm = |name: &str, row: usize| {
        let q = p.iter().find(|q| q.name == name).unwrap();
        let w: usize = q.shape[1..].iter().product();
        q.data[row * w..(row + 1) * w].iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt()
    };
    assert!(close(row_norm("actor.weight", 5), 0.01, 1e-5));
    assert!(close(row_norm("critic.weight", 0), 1.0, 1e-5));
    assert!(close(row_norm("fc.weight", 100), 2f64.sqrt(), 1e-5));
    assert!(close(row_norm("conv1.weight", 0), 2f64.sqrt(), 1e-5));
    assert!(p.iter().filter(|q| q.name.ends_with(".bias")).all(|q| q.data.iter().all(|&b| b == 0.0)));
    // Too small an image is refused with a clear error.
    let err = PolicyNet::new(&PpoNetwork::NatureCnn, &[4, 30, 84], 6, &mut Rng::new(1), &Device::Cpu).unwrap_err();
    assert!(err.contains("too small"), "{err}");
}

#[test]
fn patch_path_equals_candle_conv2d_in_values_and_gradients() {
    let net = PolicyNet::new(&PpoNetwork::NatureCnn, &[4, 84, 84], 4, &mut Rng::new(3), &Device::Cpu).unwrap();
    let n = 3;
    let obs = random_bytes(n * 4 * 84 * 84, 4);
    let (la, va) = net.forward(ObsRef::U8(&obs), n).unwrap();
    let (lb, vb) = net.forward_reference(ObsRef::U8(&obs), n).unwrap();
    let diff = |a: &Tensor, b: &Tensor| (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap();
    assert!(diff(&la, &lb) < 1e-5 && diff(&va, &vb) < 1e-4, "{} {}", diff(&la, &lb), diff(&va, &vb));
    // The same scalar of both paths: every parameter's gradient agrees.
    let w = t1(&[0.3, -1.0, 0.7, 2.0]);
    let loss = |(l, v): (Tensor, Tensor)| (l.broadcast_mul(&w).unwrap().sqr().unwrap().sum_all().unwrap() + v.sqr().unwrap().sum_all().unwrap()).unwrap();
    let ga = loss((la, va)).backward().unwrap();
    let gb = loss((lb, vb)).backward().unwrap();
    for (var, (name, _)) in net.vars().iter().zip(net.parameter_shapes()) {
        let (a, b) = (ga.get(var.as_tensor()).unwrap(), gb.get(var.as_tensor()).unwrap());
        let scale = b.abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap();
        assert!(scale > 0.0, "{name}: zero gradient");
        assert!(diff(a, b) <= 1e-4 * scale + 1e-7, "{name}: gradients differ by {} (scale {scale})", diff(a, b));
    }
}

fn cartpole_cfg() -> PpoConfig {
    PpoConfig { n_envs: 2, n_steps: 16, total_steps: 1_000_000, ..PpoConfig::cartpole() }
}

fn vec_obs(n: usize, d: usize, seed: u64) -> Vec<f32> {
    let mut r = Rng::new(seed);
    (0..n * d).map(|_| r.normal() as f32).collect()
}

#[test]
fn same_seed_same_parameters_and_actions() {
    let obs = vec_obs(64, 4, 5);
    let run = |seed: u64| {
        let mut p = Ppo::new(cartpole_cfg(), &[4], 3, seed).unwrap();
        let acts: Vec<usize> = (0..5).flat_map(|_| p.act(ObsRef::F32(&obs), 64).unwrap().actions).collect();
        (p.parameters().unwrap(), acts)
    };
    let (p1, a1) = run(7);
    let (p2, a2) = run(7);
    let (p3, a3) = run(8);
    assert_eq!(p1, p2);
    assert_eq!(a1, a2);
    assert_ne!(p1, p3);
    assert_ne!(a1, a3);
    // reinitialize(seed) draws the weights of new(seed).
    let mut p = Ppo::new(cartpole_cfg(), &[4], 3, 99).unwrap();
    p.reinitialize(7).unwrap();
    assert_eq!(p.parameters().unwrap(), p1);
    // A whole update is reproducible too.
    let train = |seed: u64| {
        let mut p = Ppo::new(cartpole_cfg(), &[4], 2, seed).unwrap();
        let last = fill_rollout(&mut p, &|t| vec_obs(2, 4, 300 + t as u64));
        let stats = p.update(ObsRef::F32(&last), &[false; 2]).unwrap();
        (p.parameters().unwrap(), stats)
    };
    let ((pa, sa), (pb, sb)) = (train(4), train(4));
    assert_eq!(pa, pb);
    assert_eq!(sa, sb);
    assert_ne!(pa, train(5).0);
    // The CNN too.
    let a = Ppo::new(PpoConfig::paper(), &[4, 84, 84], 3, 1).unwrap().parameters().unwrap();
    let b = Ppo::new(PpoConfig::paper(), &[4, 84, 84], 3, 1).unwrap().parameters().unwrap();
    assert_eq!(a, b);
}

#[test]
fn sampled_actions_follow_the_softmax_and_greedy_takes_the_argmax() {
    let mut p = Ppo::new(cartpole_cfg(), &[4], 3, 1).unwrap();
    // Zero the actor head's weights, biases (0, 1, 2): logits are the biases for every observation.
    let mut params = p.parameters().unwrap();
    for q in params.iter_mut() {
        if q.name == "actor.weight" {
            q.data.fill(0.0);
        }
        if q.name == "actor.bias" {
            q.data = vec![0.0, 1.0, 2.0];
        }
    }
    p.load_parameters(&params).unwrap();
    let n = 30_000;
    let obs = vec_obs(n, 4, 2);
    let act = p.act(ObsRef::F32(&obs), n).unwrap();
    let z: f64 = (0..3).map(|i| (i as f64).exp()).sum();
    let mut counts = [0usize; 3];
    for (&a, &lp) in act.actions.iter().zip(&act.log_probs) {
        counts[a] += 1;
        assert!(close(lp as f64, a as f64 - z.ln(), 1e-6));
    }
    for (i, &c) in counts.iter().enumerate() {
        let want = (i as f64).exp() / z;
        let got = c as f64 / n as f64;
        assert!((got - want).abs() < 0.01, "action {i}: {got} vs {want}");
    }
    assert!(p.greedy_actions(ObsRef::F32(&obs[..40]), 10).unwrap().iter().all(|&a| a == 2));
    assert_eq!(p.logits(ObsRef::F32(&obs[..4]), 1).unwrap(), vec![0.0, 1.0, 2.0]);
}

/// Fills the rollout of `p` with `obs_at(t)` observations, rewards 1 for action 0 when the observation's
/// first value is positive and for action 1 otherwise.
fn fill_rollout(p: &mut Ppo, obs_at: &dyn Fn(usize) -> Vec<f32>) -> Vec<f32> {
    let n = p.config().n_envs;
    let d = p.obs_shape()[0];
    let mut starts = vec![true; n];
    for t in 0..p.config().n_steps {
        let obs = obs_at(t);
        let act = p.act(ObsRef::F32(&obs), n).unwrap();
        let rewards: Vec<f32> = (0..n).map(|e| ((obs[e * d] > 0.0) == (act.actions[e] == 0)) as u8 as f32).collect();
        p.store(ObsRef::F32(&obs), &starts, &act, &rewards).unwrap();
        starts = vec![t % 5 == 4; n];
    }
    obs_at(p.config().n_steps)
}

#[test]
fn updates_on_a_fixed_rollout_lower_the_loss_and_anneal_the_rate() {
    let cfg = PpoConfig { total_steps: 4 * 32, ..cartpole_cfg() };
    let mut p = Ppo::new(cfg, &[4], 2, 3).unwrap();
    let last = fill_rollout(&mut p, &|t| vec_obs(2, 4, 100 + t as u64));
    let extra = p.act(ObsRef::F32(&last), 2).unwrap();
    assert!(p.store(ObsRef::F32(&last), &[false; 2], &extra, &[0.0; 2]).unwrap_err().contains("full"));
    p.finish_rollout(ObsRef::F32(&last), &[false, false]).unwrap();
    let r = p.rollout();
    // Stored time-major (t * n_envs + e) with the given start flags; the advantages are gae() of them,
    // bootstrapped from the critic's values of the observations after the rollout.
    assert_eq!(r.starts()[..4], [true, true, false, false]);
    assert_eq!(r.starts()[10..14], [true, true, false, false], "observation 5 starts an episode");
    let (_, last_v) = p.logits_values(ObsRef::F32(&last), 2).unwrap();
    let want = gae(r.rewards(), r.values(), r.starts(), &last_v, &[false, false], 0.99, 0.95);
    assert_eq!(r.advantages(), want.as_slice());
    let obs3 = vec_obs(2, 4, 103);
    assert_eq!(p.logits_values(ObsRef::F32(&obs3), 2).unwrap().1, r.values()[6..8], "act's values are the critic's");
    assert!(r.returns().iter().zip(r.advantages()).zip(r.values()).all(|((&ret, &a), &v)| (ret - a - v).abs() < 1e-6));
    let before = p.rollout_loss().unwrap();
    let mut rates = Vec::new();
    for _ in 0..4 {
        let s = p.optimise().unwrap();
        assert!(s.grad_norm.is_finite() && s.loss.is_finite());
        rates.push(s.learning_rate);
    }
    let after = p.rollout_loss().unwrap();
    let (b, a) = (scalar(&before.total), scalar(&after.total));
    assert!(a < b - 0.05, "loss {b} -> {a}");
    assert!(scalar(&after.value) < scalar(&before.value), "value loss did not fall");
    // lr0 (1 - u / 4) for u = 0, 1, 2, 3.
    let want = [2.5e-4, 1.875e-4, 1.25e-4, 0.625e-4];
    assert!(rates.iter().zip(want).all(|(r, w)| (r - w).abs() < 1e-12), "{rates:?}");
    assert_eq!(p.updates(), 4);
    // restart_schedule: full rate again.
    p.restart_schedule(1 << 20);
    assert_eq!(p.optimise().unwrap().learning_rate, 2.5e-4);
}

#[test]
fn a_cnn_update_on_images_lowers_its_loss() {
    let cfg = PpoConfig { n_envs: 2, n_steps: 8, total_steps: 1 << 20, ..PpoConfig::paper() };
    let mut p = Ppo::new(cfg, &[4, 84, 84], 3, 5).unwrap();
    let ol = 4 * 84 * 84;
    let mut starts = vec![true; 2];
    for t in 0..8 {
        let obs = random_bytes(2 * ol, 50 + t);
        let act = p.act(ObsRef::U8(&obs), 2).unwrap();
        let rewards: Vec<f32> = act.actions.iter().map(|&a| (a == 1) as u8 as f32).collect();
        p.store(ObsRef::U8(&obs), &starts, &act, &rewards).unwrap();
        starts = vec![false; 2];
    }
    assert_eq!(p.rollout().obs_bytes(), 16 * ol, "u8 observations are stored as bytes");
    let last = random_bytes(2 * ol, 99);
    p.finish_rollout(ObsRef::U8(&last), &[false; 2]).unwrap();
    let before = scalar(&p.rollout_loss().unwrap().total);
    for _ in 0..3 {
        p.optimise().unwrap();
    }
    let after = scalar(&p.rollout_loss().unwrap().total);
    assert!(after < before, "loss {before} -> {after}");
    // update() clears the rollout for the next one.
    p.update(ObsRef::U8(&last), &[false; 2]).unwrap();
    assert_eq!(p.rollout().steps(), 0);
}

#[test]
fn save_and_load_round_trip_gives_identical_logits() {
    let obs = random_bytes(2 * 4 * 84 * 84, 9);
    let a = Ppo::new(PpoConfig::paper(), &[4, 84, 84], 6, 1).unwrap();
    let mut b = Ppo::new(PpoConfig::paper(), &[4, 84, 84], 6, 2).unwrap();
    assert_ne!(a.logits(ObsRef::U8(&obs), 2).unwrap(), b.logits(ObsRef::U8(&obs), 2).unwrap());
    b.load_parameters(&a.parameters().unwrap()).unwrap();
    assert_eq!(a.logits_values(ObsRef::U8(&obs), 2).unwrap(), b.logits_values(ObsRef::U8(&obs), 2).unwrap());
    // A bad checkpoint names the parameter and changes nothing.
    let mut bad = a.parameters().unwrap();
    bad[6].shape = vec![512, 3135];
    let before = b.parameters().unwrap();
    let c = Ppo::new(PpoConfig::paper(), &[4, 84, 84], 6, 3).unwrap();
    let mut other = c.parameters().unwrap();
    other[6] = bad[6].clone();
    let err = b.load_parameters(&other).unwrap_err();
    assert!(err.contains("fc.weight"), "{err}");
    assert_eq!(b.parameters().unwrap(), before);
    let err = b.load_parameters(&other[1..]).unwrap_err();
    assert!(err.contains("`conv1.weight` missing"), "{err}");
}

#[test]
fn for_env_validates_the_spaces() {
    let env = fame_envs::make("minatar/breakout").unwrap();
    let err = Ppo::for_env(PpoConfig::paper(), env.as_ref(), 0).err().unwrap();
    assert!(err.contains("u8 image observations (C, H, W)") && err.contains("minatar/breakout"), "{err}");
    let err = Ppo::for_env(PpoConfig::cartpole(), env.as_ref(), 0).err().unwrap();
    assert!(err.contains("1-D f32"), "{err}");
    let err = Ppo::new(PpoConfig { n_minibatches: 3, ..PpoConfig::cartpole() }, &[4], 2, 0).err().unwrap();
    assert!(err.contains("multiple of n_minibatches"), "{err}");
    assert!(PpoConfig::preset("nope").unwrap_err().contains("paper or cartpole"));
    assert_eq!(PpoConfig::preset("paper").unwrap(), PpoConfig::paper());
    let c = PpoConfig::paper();
    assert_eq!((c.batch_size(), c.minibatch_size(), c.total_updates()), (1024, 256, 976));
}

/// `mean_s KL(softmax(t_s) || softmax(q_s))` in f64 over rows of `a` logits.
fn kl_by_hand(teacher: &[f32], student: &[f32], a: usize) -> f64 {
    let log_softmax = |row: &[f32]| -> Vec<f64> {
        let m = row.iter().fold(f32::MIN, |m, &x| m.max(x)) as f64;
        let z = row.iter().map(|&x| (x as f64 - m).exp()).sum::<f64>().ln() + m;
        row.iter().map(|&x| x as f64 - z).collect()
    };
    let rows = teacher.len() / a;
    let mut sum = 0.0;
    for r in 0..rows {
        let (lp, lq) = (log_softmax(&teacher[r * a..(r + 1) * a]), log_softmax(&student[r * a..(r + 1) * a]));
        sum += lp.iter().zip(&lq).map(|(p, q)| p.exp() * (p - q)).sum::<f64>();
    }
    sum / rows as f64
}

#[test]
fn the_bc_term_adds_lambda_times_the_kl_to_the_meta_policy_and_stops_after_its_steps() {
    use fame_trainers::ppo::{PolicyNet, PpoBc};
    let cfg = PpoConfig { total_steps: 1 << 20, ..cartpole_cfg() };
    let mut p = Ppo::new(cfg.clone(), &[4], 3, 11).unwrap();
    let teacher = PolicyNet::new(&cfg.network, &[4], 3, &mut fame_trainers::rng::Rng::new(77), &candle_core::Device::Cpu).unwrap();
    // A confident teacher: its policy head (initialised with std 0.01) scaled up.
    let mut tp = teacher.named_parameters().unwrap();
    tp.iter_mut().filter(|p| p.name == "actor.weight").for_each(|p| p.data.iter_mut().for_each(|w| *w *= 300.0));
    teacher.load_named_parameters(&tp).unwrap();
    let obs_at = |t: usize| vec_obs(2, 4, 300 + t as u64);
    let last = fill_rollout(&mut p, &obs_at);
    p.finish_rollout(ObsRef::F32(&last), &[false, false]).unwrap();
    let plain = p.rollout_loss().unwrap();
    assert_eq!(plain.bc_kl, None);
    // The whole rollout's states, in storage order (t * n_envs + e).
    let states: Vec<f32> = (0..cfg.n_steps).flat_map(obs_at).collect();
    let n = cfg.n_steps * cfg.n_envs;
    let (tl, _) = teacher.forward(ObsRef::F32(&states), n).unwrap();
    let want_kl = kl_by_hand(&tl.flatten_all().unwrap().to_vec1().unwrap(), &p.logits(ObsRef::F32(&states), n).unwrap(), 3);
    assert!(want_kl > 1e-4, "teacher and student should differ: {want_kl}");
    let lambda = 2.5;
    p.set_bc(Some(PpoBc { teacher, lambda, until_env_step: n as u64 })).unwrap();
    let with = p.rollout_loss().unwrap();
    assert!((with.bc_kl.unwrap() as f64 - want_kl).abs() < 1e-5, "{:?} vs {want_kl}", with.bc_kl);
    assert!((scalar(&with.total) - scalar(&plain.total) - lambda as f64 * want_kl).abs() < 1e-5);
    // Training with a strong BC term pulls the policy towards the teacher.
    let mut kls = Vec::new();
    for _ in 0..6 {
        kls.push(p.optimise().unwrap().bc_kl.expect("applies to the first rollout"));
    }
    assert!(kls[5] < kls[0] * 0.8, "BC term did not fall: {kls:?}");
    // The next rollout starts at the regulariser's last step: no BC term any more.
    p.update(ObsRef::F32(&last), &[false, false]).unwrap();
    fill_rollout(&mut p, &obs_at);
    p.finish_rollout(ObsRef::F32(&last), &[false, false]).unwrap();
    assert_eq!(p.rollout_loss().unwrap().bc_kl, None);
    assert_eq!(p.optimise().unwrap().bc_kl, None);
    // A teacher of another network is refused.
    let other = PolicyNet::new(&PpoNetwork::Mlp { hidden: vec![8] }, &[4], 3, &mut fame_trainers::rng::Rng::new(1), &candle_core::Device::Cpu).unwrap();
    assert!(p.set_bc(Some(PpoBc { teacher: other, lambda: 1.0, until_env_step: 1 })).is_err());
}

/// A progressive network (ProgressiveNet): one column is the plain network, draw for draw; K columns have
/// K networks' parameters plus a lateral adapter from every earlier column into every layer but each
/// trunk's first; PPO updates change the last column and its adapters only, the earlier columns keep their
/// bits; and the earlier columns' activations reach the output through the adapters.
#[test]
fn a_progressive_network_trains_its_last_column_only() {
    let plain = Ppo::new(cartpole_cfg(), &[4], 2, 3).unwrap();
    let one = Ppo::new(PpoConfig { columns: 1, ..cartpole_cfg() }, &[4], 2, 3).unwrap();
    assert_eq!(plain.parameters().unwrap(), one.parameters().unwrap());
    let mut p = Ppo::new(PpoConfig { columns: 3, ..cartpole_cfg() }, &[4], 2, 3).unwrap();
    let base = plain.net().parameter_count();
    // Laterals from one earlier column: actor_fc2 and critic_fc2 (64 x 64), the actor (2 x 64) and critic (1 x 64) heads.
    let lateral = 2 * 64 * 64 + 2 * 64 + 64;
    assert_eq!(p.net().parameter_count(), 3 * base + (1 + 2) * lateral, "columns 0, 1, 2 have 0, 1, 2 laterals");
    let names: Vec<String> = p.parameters().unwrap().into_iter().map(|q| q.name).collect();
    for want in ["actor_fc1.weight", "lateral1.actor_fc2.weight", "col0.critic.bias", "col1.lateral0.critic_fc2.weight"] {
        assert!(names.iter().any(|n| n == want), "{want} in {names:?}");
    }
    let before = p.parameters().unwrap();
    let last = fill_rollout(&mut p, &|t| vec_obs(2, 4, 200 + t as u64));
    p.finish_rollout(ObsRef::F32(&last), &[false, false]).unwrap();
    for _ in 0..3 {
        p.optimise().unwrap();
    }
    let after = p.parameters().unwrap();
    for (b, a) in before.iter().zip(&after) {
        let held = b.name.starts_with("col");
        let same = b.data.iter().zip(&a.data).all(|(x, y)| x.to_bits() == y.to_bits());
        assert_eq!(same, held, "{}: {}", b.name, if held { "an earlier column moved" } else { "the last column did not train" });
    }
    // The earlier columns matter: zeroing column 0's features' adapters into column 2's heads changes its output.
    let obs = vec_obs(3, 4, 9);
    let (l0, _) = p.logits_values(ObsRef::F32(&obs), 3).unwrap();
    let mut cut = p.parameters().unwrap();
    cut.iter_mut().filter(|q| q.name == "lateral0.actor.weight").for_each(|q| q.data.iter_mut().for_each(|w| *w = 0.0));
    p.load_parameters(&cut).unwrap();
    let (l1, _) = p.logits_values(ObsRef::F32(&obs), 3).unwrap();
    assert_ne!(l0, l1);
}

/// The authors' Atari ProgressiveNet (`Composition::ProgressiveTrunk`): laterals into the trunk alone, so
/// K columns have K networks' parameters plus the trunk's adapters, no adapter into an actor or critic
/// head; the earlier columns still reach the output through the trunk; training moves the last column only.
#[test]
fn a_trunk_progressive_network_has_no_head_laterals() {
    let cfg = PpoConfig { columns: 3, composition: Composition::ProgressiveTrunk, ..cartpole_cfg() };
    let mut p = Ppo::new(cfg, &[4], 2, 3).unwrap();
    let base = Ppo::new(cartpole_cfg(), &[4], 2, 3).unwrap().net().parameter_count();
    // Laterals from one earlier column: actor_fc2 and critic_fc2 (64 x 64) alone.
    assert_eq!(p.net().parameter_count(), 3 * base + (1 + 2) * 2 * 64 * 64);
    let names: Vec<String> = p.parameters().unwrap().into_iter().map(|q| q.name).collect();
    assert!(names.iter().any(|n| n == "lateral1.actor_fc2.weight") && names.iter().any(|n| n == "col1.lateral0.critic_fc2.weight"), "{names:?}");
    assert!(!names.iter().any(|n| n.contains("lateral") && (n.ends_with(".actor.weight") || n.ends_with(".critic.weight"))), "{names:?}");
    let obs = vec_obs(3, 4, 9);
    let (l0, _) = p.logits_values(ObsRef::F32(&obs), 3).unwrap();
    let mut cut = p.parameters().unwrap();
    cut.iter_mut().filter(|q| q.name == "lateral0.actor_fc2.weight").for_each(|q| q.data.iter_mut().for_each(|w| *w = 0.0));
    p.load_parameters(&cut).unwrap();
    assert_ne!(l0, p.logits_values(ObsRef::F32(&obs), 3).unwrap().0, "column 0 reaches the output through the trunk");
    let before = p.parameters().unwrap();
    let last = fill_rollout(&mut p, &|t| vec_obs(2, 4, 200 + t as u64));
    p.finish_rollout(ObsRef::F32(&last), &[false, false]).unwrap();
    p.optimise().unwrap();
    for (b, a) in before.iter().zip(&p.parameters().unwrap()) {
        assert_eq!(b.data == a.data, b.name.starts_with("col"), "{}", b.name);
    }
}

/// ProgressiveNet's task switch and task views by name: a stored network's last column becomes the held
/// `col{k}.*` of the grown one, whose fresh last column comes from a fresh network; the view of column p
/// is the network at the end of task p, which plays as that stored network did.
#[test]
fn growing_columns_and_viewing_one_keep_the_stored_networks() {
    use fame_trainers::columns::{column_view, grow_columns};
    let two = Ppo::new(PpoConfig { columns: 2, ..cartpole_cfg() }, &[4], 2, 5).unwrap();
    let three = Ppo::new(PpoConfig { columns: 3, ..cartpole_cfg() }, &[4], 2, 6).unwrap();
    let grown = grow_columns(&two.parameters().unwrap(), &three.parameters().unwrap(), 2);
    let net = PolicyNet::from_parameters(&cartpole_cfg().network, &[4], 2, (3, Composition::Progressive), &grown).unwrap();
    let obs = vec_obs(4, 4, 1);
    let view = column_view(&net.named_parameters().unwrap(), 3, 1);
    let back = PolicyNet::from_parameters(&cartpole_cfg().network, &[4], 2, (2, Composition::Progressive), &view).unwrap();
    assert_eq!(back.named_parameters().unwrap(), two.parameters().unwrap(), "the view of column 1 is the stored network");
    assert_eq!(back.forward(ObsRef::F32(&obs), 4).unwrap().0.to_vec2::<f32>().unwrap(), two.logits_values(ObsRef::F32(&obs), 4).unwrap().0.chunks(2).map(|c| c.to_vec()).collect::<Vec<_>>());
    let first = column_view(&grown, 3, 0);
    assert!(first.iter().all(|p| !p.name.starts_with("col") && !p.name.starts_with("lateral")), "column 0 alone is a plain network");
    let last = column_view(&grown, 3, 2);
    assert_eq!(last.len(), grown.len());
    // The last column's adapters from each of the two earlier ones: actor_fc2, critic_fc2, actor, critic.
    assert_eq!(grown.iter().filter(|p| p.name.starts_with("lateral")).count(), 2 * 4);
}

/// Two CNN learners of one seed on the same rollouts of random frames, one through the written-out update
/// and one through candle's autograd (`set_autograd`), with the meta warm-up's BC term on: after two updates
/// (2 x 2 epochs x 2 minibatches) their statistics and parameters agree; the written-out one on two threads
/// gives bit-identical parameters to one thread.
#[test]
fn the_written_out_cnn_update_equals_candles_autograd_over_whole_updates() {
    written_out_equals_autograd_over_whole_updates(1, Composition::Progressive, true);
}

/// The same for ProgressiveNet's and CompoNet's networks of three columns (without the BC term, which only
/// FAME's plain network takes): every parameter, the held columns' and the training one's, agrees.
#[test]
fn the_written_out_column_updates_equal_candles_autograd_over_whole_updates() {
    for composition in [Composition::Progressive, Composition::ProgressiveTrunk, Composition::CompoNet] {
        written_out_equals_autograd_over_whole_updates(3, composition, false);
    }
}

fn written_out_equals_autograd_over_whole_updates(columns: usize, composition: Composition, bc: bool) {
    use fame_trainers::ppo::{PolicyNet, PpoBc};
    let (shape, a) = ([4usize, 44, 52], 4usize);
    let ol: usize = shape.iter().product();
    let cfg = PpoConfig { n_envs: 2, n_steps: 10, update_epochs: 2, n_minibatches: 2, total_steps: 1 << 20, columns, composition, ..PpoConfig::paper() };
    let learner = |autograd: bool, threads: usize| {
        let mut p = Ppo::new(cfg.clone(), &shape, a, 9).unwrap();
        p.set_autograd(autograd);
        p.set_update_threads(threads);
        if bc {
            let teacher = PolicyNet::new(&cfg.network, &shape, a, &mut Rng::new(31), &Device::Cpu).unwrap();
            let mut tp = teacher.named_parameters().unwrap();
            tp.iter_mut().filter(|p| p.name == "actor.weight").for_each(|p| p.data.iter_mut().for_each(|w| *w *= 100.0));
            teacher.load_named_parameters(&tp).unwrap();
            p.set_bc(Some(PpoBc { teacher, lambda: 0.5, until_env_step: 20 })).unwrap();
        }
        let mut stats = Vec::new();
        for u in 0..2u64 {
            let mut starts = vec![u == 0; 2];
            for t in 0..cfg.n_steps as u64 {
                let obs = random_bytes(2 * ol, 100 * u + t);
                let act = p.act(ObsRef::U8(&obs), 2).unwrap();
                let rewards: Vec<f32> = act.actions.iter().map(|&x| (x == 1) as u8 as f32).collect();
                p.store(ObsRef::U8(&obs), &starts, &act, &rewards).unwrap();
                starts = vec![false; 2];
            }
            stats.push(p.update(ObsRef::U8(&random_bytes(2 * ol, 1000 + u)), &[false; 2]).unwrap());
        }
        (p.parameters().unwrap(), stats)
    };
    let (reference, ref_stats) = learner(true, 1);
    let (ours, stats) = learner(false, 1);
    let (ours2, _) = learner(false, 2);
    assert_eq!(ours, ours2, "two update threads change the result");
    assert!(!bc || (ref_stats[0].bc_kl.is_some() && ref_stats[1].bc_kl.is_none()), "BC applies to the first rollout only");
    for (s, r) in stats.iter().zip(&ref_stats) {
        for (name, x, y) in [
            ("loss", s.loss, r.loss),
            ("policy", s.policy_loss, r.policy_loss),
            ("value", s.value_loss, r.value_loss),
            ("entropy", s.entropy, r.entropy),
            ("approx_kl", s.approx_kl, r.approx_kl),
            ("clip_frac", s.clip_frac, r.clip_frac),
            ("grad_norm", s.grad_norm, r.grad_norm),
            ("bc_kl", s.bc_kl.unwrap_or(0.0), r.bc_kl.unwrap_or(0.0)),
        ] {
            assert!(close(x as f64, y as f64, 1e-3), "{columns} {composition:?}, {name}: written out {x}, autograd {y}");
        }
    }
    for (p, q) in ours.iter().zip(&reference) {
        assert_eq!(p.name, q.name);
        let scale = q.data.iter().fold(0f32, |m, x| m.max(x.abs())).max(1e-3);
        let diff = p.data.iter().zip(&q.data).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
        assert!(diff <= 1e-4 * scale, "{columns} {composition:?}, {}: parameters differ by {diff} (scale {scale})", p.name);
    }
}
