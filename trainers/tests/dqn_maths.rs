//! DQN maths on hand-computed cases: TD targets (terminated vs truncated), the loss values (MSE, Huber),
//! the first Adam step's direction, softmax with temperature, target-copy semantics, the update
//! schedule, save/load and re-initialisation.

use fame_trainers::dqn::{softmax_with_temperature, td_targets};
use fame_trainers::{Dqn, DqnConfig, Epsilon, NamedParam, TdLoss, Transition};

const OBS: [usize; 3] = [10, 10, 7];
const OBS_LEN: usize = 700;

fn obs(seed: u8) -> Vec<u8> {
    (0..OBS_LEN).map(|i| ((i * 7 + seed as usize * 13) % 5 == 0) as u8).collect()
}

/// Zero weights everywhere, `head.bias = bias`: Q(s, a) = bias[a] for every state.
fn bias_only(dqn: &Dqn, bias: &[f32]) -> Vec<NamedParam> {
    let mut p = dqn.parameters().unwrap();
    for x in p.iter_mut() {
        x.data.iter_mut().for_each(|v| *v = 0.0);
        if x.name == "head.bias" {
            x.data.copy_from_slice(bias);
        }
    }
    p
}

fn cfg_with(loss: TdLoss, lr: f64) -> DqnConfig {
    DqnConfig { loss, lr, ..DqnConfig::paper() }
}

#[test]
fn td_targets_hand_computed_terminated_stops_truncated_bootstraps() {
    let rewards = [1.0, 0.5, -1.0, 0.0];
    // Second: terminated. Third: cut by the time limit (truncated), stored as not terminated.
    let terminated = [false, true, false, false];
    let next_q = [0.0, 2.0, -1.0, /**/ 5.0, 9.0, 1.0, /**/ -3.0, -2.0, -4.0, /**/ 0.5, 0.25, 0.0];
    let mut out = [0.0; 4];
    td_targets(&rewards, &terminated, &next_q, 3, 0.9, &mut out);
    let want = [1.0 + 0.9 * 2.0, 0.5, -1.0 + 0.9 * -2.0, 0.9 * 0.5];
    for (o, w) in out.iter().zip(want) {
        assert!((o - w).abs() < 1e-6, "{out:?} vs {want:?}");
    }
}

fn hand_batch<'a>(o: &'a [Vec<u8>]) -> Vec<Transition<'a>> {
    vec![
        Transition { obs: &o[0], action: 0, reward: 1.0, next_obs: &o[1], terminated: false },
        Transition { obs: &o[1], action: 2, reward: 0.5, next_obs: &o[2], terminated: true },
        // truncated by a time limit: not terminated, bootstraps
        Transition { obs: &o[2], action: 1, reward: -1.0, next_obs: &o[3], terminated: false },
    ]
}

#[test]
fn loss_values_hand_computed_through_the_networks() {
    let o: Vec<Vec<u8>> = (0..4).map(obs).collect();
    let batch = hand_batch(&o);
    // Q = [1, 2, 3] everywhere; max_a Q_target = 3; gamma 0.99.
    // y = [1 + 2.97, 0.5, -1 + 2.97]; Q(s,a) = [1, 3, 2]; d = [-2.97, 2.5, 0.03].
    let d = [-2.97f64, 2.5, 0.03];
    let mse = d.iter().map(|x| x * x).sum::<f64>() / 3.0;
    let huber = d.iter().map(|x: &f64| if x.abs() <= 1.0 { 0.5 * x * x } else { x.abs() - 0.5 }).sum::<f64>() / 3.0;
    for (loss, want) in [(TdLoss::Mse, mse), (TdLoss::Huber { delta: 1.0 }, huber)] {
        let mut dqn = Dqn::new(cfg_with(loss, 1e-3), OBS, 3, 0).unwrap();
        let p = bias_only(&dqn, &[1.0, 2.0, 3.0]);
        dqn.load_parameters(&p).unwrap();
        let y = dqn.targets_on(&batch).unwrap();
        for (a, b) in y.iter().zip([3.97f32, 0.5, 1.97]) {
            assert!((a - b).abs() < 1e-5, "targets {y:?}");
        }
        let l = dqn.loss_on(&batch).unwrap() as f64;
        assert!((l - want).abs() < 1e-5, "{loss:?}: loss {l}, hand-computed {want}");
    }
    // Huber with delta 2: 0.5 d^2 inside, delta (|d| - delta/2) outside.
    let mut dqn = Dqn::new(cfg_with(TdLoss::Huber { delta: 2.0 }, 1e-3), OBS, 3, 0).unwrap();
    dqn.load_parameters(&bias_only(&dqn, &[1.0, 2.0, 3.0])).unwrap();
    let want = d.iter().map(|x: &f64| if x.abs() <= 2.0 { 0.5 * x * x } else { 2.0 * (x.abs() - 1.0) }).sum::<f64>() / 3.0;
    let l = dqn.loss_on(&batch).unwrap() as f64;
    assert!((l - want).abs() < 1e-5, "huber(2): {l} vs {want}");
}

#[test]
fn first_adam_step_moves_each_bias_by_lr_against_its_gradient() {
    let o: Vec<Vec<u8>> = (0..4).map(obs).collect();
    let batch = hand_batch(&o);
    let mut dqn = Dqn::new(cfg_with(TdLoss::Mse, 1e-3), OBS, 3, 0).unwrap();
    dqn.load_parameters(&bias_only(&dqn, &[1.0, 2.0, 3.0])).unwrap();
    dqn.update_on(&batch).unwrap();
    // dL/db_a = (2/3) sum_{i: a_i = a} d_i: a0 -> -1.98 (up), a2 -> +1.67 (down), a1 -> +0.02 (down).
    // Adam's first step is lr * g / (|g| + eps) = lr * sign(g) per element.
    let p = dqn.parameters().unwrap();
    let b = &p.iter().find(|x| x.name == "head.bias").unwrap().data;
    let want = [1.001f32, 1.999, 2.999];
    for (x, w) in b.iter().zip(want) {
        assert!((x - w).abs() < 1e-6, "head.bias after one Adam step {b:?}, want {want:?}");
    }
    // Hidden activations are 0, so no other weight gets a gradient.
    for x in p.iter().filter(|x| x.name != "head.bias") {
        assert!(x.data.iter().all(|&v| v == 0.0), "{} changed", x.name);
    }
    // The loss then falls.
    let l1 = dqn.loss_on(&batch).unwrap();
    let mut fresh = Dqn::new(cfg_with(TdLoss::Mse, 1e-3), OBS, 3, 0).unwrap();
    fresh.load_parameters(&bias_only(&fresh, &[1.0, 2.0, 3.0])).unwrap();
    assert!(l1 < fresh.loss_on(&batch).unwrap());
}

#[test]
fn softmax_policy_with_temperature() {
    let mut out = [0.0f32; 3];
    softmax_with_temperature(&[1.0, 2.0, 3.0], 0.5, &mut out);
    let e = [(-4f64).exp(), (-2f64).exp(), 1.0];
    let s: f64 = e.iter().sum();
    for (o, x) in out.iter().zip(e) {
        assert!((*o as f64 - x / s).abs() < 1e-6, "{out:?}");
    }
    softmax_with_temperature(&[1.0, 2.0, 3.0], 1e4, &mut out);
    assert!(out.iter().all(|p| (p - 1.0 / 3.0).abs() < 1e-3));
    softmax_with_temperature(&[1000.0, 0.0, 999.0], 1.0, &mut out); // stable for large values
    assert!((out[0] - 1.0 / (1.0 + (-1f32).exp())).abs() < 1e-6 && out[1] == 0.0);

    let mut dqn = Dqn::new(DqnConfig::paper(), OBS, 3, 0).unwrap();
    dqn.load_parameters(&bias_only(&dqn, &[1.0, 2.0, 3.0])).unwrap();
    let pi = dqn.policy(&obs(0), 0.5).unwrap();
    for (o, x) in pi.iter().zip(e) {
        assert!((*o as f64 - x / s).abs() < 1e-6, "{pi:?}");
    }
    assert_eq!(dqn.greedy_action(&obs(0)).unwrap(), 2);
}

#[test]
fn target_network_is_a_hard_copy_made_only_on_sync() {
    let o: Vec<Vec<u8>> = (0..4).map(obs).collect();
    let batch = hand_batch(&o);
    let mut dqn = Dqn::new(cfg_with(TdLoss::Mse, 1e-2), OBS, 3, 1).unwrap();
    assert_eq!(dqn.parameters().unwrap(), dqn.target_parameters().unwrap());
    let before = dqn.target_q_values(&o[1], 1).unwrap();
    let y_before = dqn.targets_on(&batch).unwrap();
    for _ in 0..3 {
        dqn.update_on(&batch).unwrap();
    }
    assert_ne!(dqn.parameters().unwrap(), dqn.target_parameters().unwrap());
    assert_eq!(dqn.target_q_values(&o[1], 1).unwrap(), before, "target moved without a sync");
    assert_eq!(dqn.targets_on(&batch).unwrap(), y_before, "TD targets must come from the target network");
    assert_ne!(dqn.q_values(&o[1], 1).unwrap(), before);
    dqn.sync_target().unwrap();
    assert_eq!(dqn.parameters().unwrap(), dqn.target_parameters().unwrap());
    assert_eq!(dqn.target_q_values(&o[1], 1).unwrap(), dqn.q_values(&o[1], 1).unwrap());
    // A copy, not a share: a further update moves the online network only.
    dqn.update_on(&batch).unwrap();
    assert_ne!(dqn.parameters().unwrap(), dqn.target_parameters().unwrap());
}

#[test]
fn update_and_target_schedule_follow_the_config() {
    let cfg = DqnConfig {
        batch_size: 4,
        learning_starts: 10,
        update_every: 2,
        target_update_every: 5,
        lr: 1e-2,
        ..DqnConfig::paper()
    };
    let mut dqn = Dqn::new(cfg, OBS, 6, 3).unwrap();
    let mut same = Vec::new();
    for t in 1..=16u64 {
        let l = dqn.observe(&obs(t as u8), (t % 6) as usize, 1.0, &obs(t as u8 + 1), t % 7 == 0).unwrap();
        assert_eq!(l.is_some(), t >= 10 && t % 2 == 0, "step {t}");
        same.push(dqn.parameters().unwrap() == dqn.target_parameters().unwrap());
    }
    assert_eq!(dqn.updates(), 4); // steps 10, 12, 14, 16
    assert_eq!(dqn.env_steps(), 16);
    // Equal until the first update (step 10, followed by the sync of step 10), apart after 12, synced at 15.
    let want: Vec<bool> = (1..=16).map(|t| t <= 11 || t == 15).collect();
    assert_eq!(same, want);
}

#[test]
fn epsilon_schedules() {
    let e = Epsilon::Linear { start: 1.0, end: 0.1, steps: 100, after: 0 };
    assert_eq!(e.value(0), 1.0);
    assert!((e.value(50) - 0.55).abs() < 1e-12);
    assert_eq!(e.value(100), 0.1);
    assert_eq!(e.value(10_000), 0.1);
    let e = Epsilon::Linear { start: 1.0, end: 0.1, steps: 100, after: 20 };
    assert_eq!(e.value(19), 1.0);
    assert_eq!(e.value(20), 1.0);
    assert!((e.value(70) - 0.55).abs() < 1e-12);
    assert_eq!(e.value(120), 0.1);
    assert_eq!(Epsilon::Constant(0.1).value(7), 0.1);
    // Behaviour actions with epsilon 1 are uniform, with epsilon 0 greedy.
    let mut dqn = Dqn::new(DqnConfig { epsilon: Epsilon::Constant(1.0), ..DqnConfig::paper() }, OBS, 6, 0).unwrap();
    let mut counts = [0; 6];
    for _ in 0..6000 {
        counts[dqn.behaviour_action(&obs(0)).unwrap()] += 1;
    }
    assert!(counts.iter().all(|&c| (800..1200).contains(&c)), "{counts:?}");
    let mut dqn = Dqn::new(DqnConfig { epsilon: Epsilon::Constant(0.0), ..DqnConfig::paper() }, OBS, 6, 0).unwrap();
    let g = dqn.greedy_action(&obs(0)).unwrap();
    assert!((0..50).all(|_| dqn.behaviour_action(&obs(0)).unwrap() == g));
}

#[test]
fn save_load_round_trip_gives_identical_q_values_and_reinit_is_seeded() {
    let o: Vec<Vec<u8>> = (0..4).map(obs).collect();
    let batch = hand_batch(&o);
    let mut a = Dqn::new(DqnConfig::minatar_original(), OBS, 6, 11).unwrap();
    for _ in 0..3 {
        a.update_on(&batch).unwrap();
    }
    let saved = a.parameters().unwrap();
    let names: Vec<&str> = saved.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["conv.weight", "conv.bias", "fc.weight", "fc.bias", "head.weight", "head.bias"]);
    assert_eq!(saved[0].shape, vec![16, 7, 3, 3]);
    assert_eq!(saved[2].shape, vec![128, 16 * 64]);
    let all: Vec<u8> = o.concat();
    let mut b = Dqn::new(DqnConfig::minatar_original(), OBS, 6, 99).unwrap();
    assert_ne!(b.q_values(&all, 4).unwrap(), a.q_values(&all, 4).unwrap());
    b.load_parameters(&saved).unwrap();
    assert_eq!(b.q_values(&all, 4).unwrap(), a.q_values(&all, 4).unwrap());
    assert_eq!(b.target_q_values(&all, 4).unwrap(), a.q_values(&all, 4).unwrap());
    // Wrong shapes and missing names are refused, naming the parameter.
    let mut bad = saved.clone();
    bad[2].shape = vec![256, 2048];
    let err = b.load_parameters(&bad).unwrap_err();
    assert!(err.contains("fc.weight"), "{err}");
    let err = b.load_parameters(&saved[1..]).unwrap_err();
    assert!(err.contains("conv.weight"), "{err}");
    // Re-initialisation: fresh weights fixed by the seed.
    b.reinitialize(5).unwrap();
    let r1 = b.parameters().unwrap();
    assert_ne!(r1, saved);
    assert_eq!(b.parameters().unwrap(), b.target_parameters().unwrap());
    b.reinitialize(5).unwrap();
    assert_eq!(b.parameters().unwrap(), r1);
    // Same seed, same learner: construction is deterministic.
    let c = Dqn::new(DqnConfig::minatar_original(), OBS, 6, 11).unwrap();
    let d = Dqn::new(DqnConfig::minatar_original(), OBS, 6, 11).unwrap();
    assert_eq!(c.parameters().unwrap(), d.parameters().unwrap());
}

#[test]
fn training_is_deterministic_for_a_seed_on_native_minatar() {
    let run = |seed| {
        let mut env = fame_envs::make("minatar/breakout?obs=shared7").unwrap();
        let cfg = DqnConfig { batch_size: 8, learning_starts: 8, target_update_every: 50, lr: 1e-3, ..DqnConfig::paper() };
        let mut dqn = Dqn::for_env(cfg, env.as_ref(), seed).unwrap();
        assert_eq!(*dqn.net_config(), fame_trainers::QNetConfig::paper(10, 10, 7, 6));
        let mut o = vec![0u8; OBS_LEN];
        let mut losses = Vec::new();
        for _ in 0..200 {
            match env.observation() {
                fame_envs::ObsRef::U8(b) => o.copy_from_slice(b),
                _ => unreachable!(),
            }
            let a = dqn.behaviour_action(&o).unwrap();
            let s = env.step(fame_envs::ActionRef::Discrete(a as i64)).unwrap();
            let next = match env.observation() {
                fame_envs::ObsRef::U8(b) => b.to_vec(),
                _ => unreachable!(),
            };
            if let Some(l) = dqn.observe(&o, a, s.reward as f32, &next, s.terminated).unwrap() {
                losses.push(l);
            }
            if s.terminated || s.truncated {
                env.reset(None).unwrap();
            }
        }
        (losses, dqn.parameters().unwrap())
    };
    let (l1, p1) = run(4);
    let (l2, p2) = run(4);
    assert!(!l1.is_empty());
    assert_eq!(l1, l2);
    assert_eq!(p1, p2);
}
