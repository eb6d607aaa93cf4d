//! The meta actor's losses (FAME-KL, FAME-WD) against hand-computed values, the equal weight per task,
//! and integration fitting a planted teacher.

use fame_trainers::fame::meta::IntegrateConfig;
use fame_trainers::fame::meta_policy::{integrate_actor, objective, PolicyDivergence, PolicyMetaSource};
use fame_trainers::rng::Rng;
use fame_trainers::sac::{squashed_gaussian_log_prob_f64, Actor, ActorSpec};
use fame_trainers::NamedParam;

const SPEC: ActorSpec = ActorSpec { obs_dim: 1, act_dim: 1, hidden: 1, log_std_min: -5.0, log_std_max: 2.0, columns: 1, composition: fame_trainers::columns::Composition::Progressive };

fn p(name: &str, shape: &[usize], data: &[f32]) -> NamedParam {
    NamedParam { name: format!("actor.{name}"), shape: shape.to_vec(), data: data.to_vec() }
}

/// obs x >= 0: mean = 2 x + 0.5; raw log-std 0, so log_std = -5 + 3.5 (tanh 0 + 1) = -1.5.
fn hand_actor() -> Actor {
    let params = [
        p("fc1.weight", &[1, 1], &[1.0]),
        p("fc1.bias", &[1], &[0.0]),
        p("fc2.weight", &[1, 1], &[1.0]),
        p("fc2.bias", &[1], &[0.0]),
        p("fc_mean.weight", &[1, 1], &[2.0]),
        p("fc_mean.bias", &[1], &[0.5]),
        p("fc_logstd.weight", &[1, 1], &[0.0]),
        p("fc_logstd.bias", &[1], &[0.0]),
    ];
    Actor::from_parameters(&SPEC, &params).unwrap()
}

#[test]
fn wd_is_the_closed_form_w2_on_mean_and_std() {
    let actor = hand_actor();
    let sigma = (-1.5f64).exp();
    // One sample at x = 1: mean 2.5, std e^-1.5; teacher N(2.0, 0.5^2).
    let data = PolicyMetaSource { obs: &[1.0], actions: &[0.0], tasks: &[0], targets: Some((&[2.0], &[0.5])) };
    let want = 0.5f64.powi(2) + (sigma - 0.5).powi(2);
    let got = objective(&actor, &data, PolicyDivergence::Wd).unwrap() as f64;
    assert!((got - want).abs() < 1e-6, "{got} vs {want} (0.326657 by hand)");
    assert!((want - 0.326657).abs() < 1e-6);
    // The teacher's own outputs give zero.
    let data = PolicyMetaSource { targets: Some((&[2.5], &[sigma as f32])), ..data };
    assert!(objective(&actor, &data, PolicyDivergence::Wd).unwrap().abs() < 1e-7);
}

#[test]
fn kl_is_the_nll_of_the_stored_squashed_action() {
    let actor = hand_actor();
    let a = 2.0f64.tanh();
    let data = PolicyMetaSource { obs: &[1.0], actions: &[a as f32], tasks: &[0], targets: None };
    let want = -squashed_gaussian_log_prob_f64(&[2.5], &[-1.5], &[2.0]);
    let got = objective(&actor, &data, PolicyDivergence::Kl).unwrap() as f64;
    // By hand: log N(2; 2.5, e^-1.5) = -1.929631, log(1 - tanh(2)^2) = -2.650005: NLL -0.720375.
    assert!((want + 0.720375).abs() < 1e-5, "{want}");
    assert!((got - want).abs() < 2e-4, "{got} vs {want}");
    // An action at the edge of the box is clamped, not infinite.
    let data = PolicyMetaSource { actions: &[1.0], ..data };
    assert!(objective(&actor, &data, PolicyDivergence::Kl).unwrap().is_finite());
}

#[test]
fn every_task_weighs_the_same() {
    let actor = hand_actor();
    // Task 0: three samples at x = 1 (loss 0.25 each against mean 2.0, exact std); task 1: one sample at
    // x = 0 (mean 0.5, loss 1.0 against mean 1.5).
    let s = (-1.5f32).exp();
    let data = PolicyMetaSource {
        obs: &[1.0, 1.0, 1.0, 0.0],
        actions: &[0.0; 4],
        tasks: &[0, 0, 0, 1],
        targets: Some((&[2.0, 2.0, 2.0, 1.5], &[s, s, s, s])),
    };
    let got = objective(&actor, &data, PolicyDivergence::Wd).unwrap();
    assert!((got - 0.625).abs() < 1e-6, "mean of the task means (0.25 + 1.0) / 2, not of the samples: {got}");
}

#[test]
fn integration_fits_a_planted_teacher_and_checks_its_input() {
    let spec = ActorSpec { obs_dim: 6, act_dim: 2, hidden: 32, log_std_min: -5.0, log_std_max: 2.0, columns: 1, composition: fame_trainers::columns::Composition::Progressive };
    let teacher = Actor::fresh(&spec, 1.0, 7).unwrap();
    let student = Actor::fresh(&spec, 1.0, 8).unwrap();
    let mut rng = Rng::new(3);
    let n = 256;
    let obs: Vec<f32> = (0..n * 6).map(|_| rng.normal() as f32).collect();
    let (means, stds) = teacher.mean_std(&obs, n).unwrap();
    let tasks: Vec<u16> = (0..n).map(|i| (i * 2 / n) as u16).collect();
    let actions = vec![0.0; n * 2];
    let data = PolicyMetaSource { obs: &obs, actions: &actions, tasks: &tasks, targets: Some((&means, &stds)) };
    let cfg = IntegrateConfig { epochs: 60, batch_size: 64, lr: 3e-3, lr_decay: 1.0, ..IntegrateConfig::paper() };
    let report = integrate_actor(&student, &data, PolicyDivergence::Wd, &cfg).unwrap();
    assert_eq!((report.samples, report.tasks, report.updates), (n, 2, 60 * 4));
    assert!(report.loss_after < 0.1 * report.loss_before, "{} -> {}", report.loss_before, report.loss_after);
    // Deterministic for a seed.
    let again = Actor::fresh(&spec, 1.0, 8).unwrap();
    let r2 = integrate_actor(&again, &data, PolicyDivergence::Wd, &cfg).unwrap();
    assert_eq!(report.epoch_losses, r2.epoch_losses);

    let no_targets = PolicyMetaSource { targets: None, ..data };
    let e = integrate_actor(&student, &no_targets, PolicyDivergence::Wd, &cfg).unwrap_err();
    assert!(e.contains("mean and std"), "{e}");
    let short = PolicyMetaSource { obs: &obs[..10], ..data };
    let e = objective(&student, &short, PolicyDivergence::Kl).unwrap_err();
    assert!(e.contains("do not fit"), "{e}");
}

// Categorical meta policies (PPO).

use fame_envs::ObsRef;
use fame_trainers::fame::meta_policy::{categorical_objective, integrate_categorical, CategoricalMetaSource};
use fame_trainers::ppo::PolicyNet;
use fame_trainers::PpoNetwork;

/// An MLP policy of one tanh unit: `h = tanh(x0 + x1)`, logits `(2h, -h, 0.5)`.
fn hand_policy() -> PolicyNet {
    let net = PolicyNet::new(&PpoNetwork::Mlp { hidden: vec![1] }, &[2], 3, &mut Rng::new(0), &candle_core::Device::Cpu).unwrap();
    let q = |name: &str, shape: &[usize], data: &[f32]| NamedParam { name: name.into(), shape: shape.to_vec(), data: data.to_vec() };
    net.load_named_parameters(&[
        q("actor_fc1.weight", &[1, 2], &[1.0, 1.0]),
        q("actor_fc1.bias", &[1], &[0.0]),
        q("critic_fc1.weight", &[1, 2], &[0.3, -0.2]),
        q("critic_fc1.bias", &[1], &[0.1]),
        q("actor.weight", &[3, 1], &[2.0, -1.0, 0.0]),
        q("actor.bias", &[3], &[0.0, 0.0, 0.5]),
        q("critic.weight", &[1, 1], &[1.0]),
        q("critic.bias", &[1], &[0.0]),
    ])
    .unwrap();
    net
}

fn nll_by_hand(x: [f64; 2], a: usize) -> f64 {
    let h = (x[0] + x[1]).tanh();
    let logits = [2.0 * h, -h, 0.5];
    let z = logits.iter().map(|l| l.exp()).sum::<f64>().ln();
    z - logits[a]
}

#[test]
fn categorical_kl_is_the_nll_of_the_stored_action_with_equal_task_weight() {
    let net = hand_policy();
    let obs = [0.3f32, 0.4, -1.0, 0.2, 0.9, 0.9];
    let one = CategoricalMetaSource { obs: ObsRef::F32(&obs[..2]), actions: &[1], tasks: &[0] };
    let got = categorical_objective(&net, &one).unwrap() as f64;
    assert!((got - nll_by_hand([0.3, 0.4], 1)).abs() < 1e-6, "{got}");
    // Task 0 has two samples, task 1 one: the objective is the mean of the two task means.
    let three = CategoricalMetaSource { obs: ObsRef::F32(&obs), actions: &[1, 0, 2], tasks: &[0, 0, 1] };
    let want = ((nll_by_hand([0.3, 0.4], 1) + nll_by_hand([-1.0, 0.2], 0)) / 2.0 + nll_by_hand([0.9, 0.9], 2)) / 2.0;
    assert!((categorical_objective(&net, &three).unwrap() as f64 - want).abs() < 1e-6);
    // Bad input is named, not a panic.
    let bad = CategoricalMetaSource { obs: ObsRef::F32(&obs[..2]), actions: &[3], tasks: &[0] };
    assert!(categorical_objective(&net, &bad).unwrap_err().contains("out of range"));
    let bad = CategoricalMetaSource { obs: ObsRef::F32(&obs[..3]), actions: &[0], tasks: &[0] };
    assert!(categorical_objective(&net, &bad).unwrap_err().contains("do not fit"));
}

#[test]
fn categorical_integration_fits_a_planted_teacher_and_leaves_the_critic() {
    // Two tasks whose teacher takes action 0 when x0 > 0 (task 0) or action 2 when x1 > 0 (task 1), else 1.
    let mut rng = Rng::new(5);
    let (mut obs, mut actions, mut tasks) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..400 {
        let x = [rng.uniform() as f32 * 2.0 - 1.0, rng.uniform() as f32 * 2.0 - 1.0];
        let t = (i % 2) as u16;
        let a = match t {
            0 if x[0] > 0.0 => 0,
            1 if x[1] > 0.0 => 2,
            _ => 1,
        };
        obs.extend_from_slice(&[x[0], x[1], t as f32]);
        actions.push(a);
        tasks.push(t);
    }
    let net = PolicyNet::new(&PpoNetwork::Mlp { hidden: vec![32] }, &[3], 3, &mut Rng::new(1), &candle_core::Device::Cpu).unwrap();
    let critic_before: Vec<_> = net.named_parameters().unwrap().into_iter().filter(|p| p.name.starts_with("critic")).collect();
    let data = CategoricalMetaSource { obs: ObsRef::F32(&obs), actions: &actions, tasks: &tasks };
    let cfg = IntegrateConfig { epochs: 60, batch_size: 32, batches_per_epoch: None, lr: 1e-2, lr_decay: 0.95, decay_every: 10, seed: 3 };
    let report = integrate_categorical(&net, &data, &cfg).unwrap();
    assert!(report.loss_after < 0.3 * report.loss_before, "{} -> {}", report.loss_before, report.loss_after);
    let (logits, _) = net.forward(ObsRef::F32(&obs), actions.len()).unwrap();
    let logits: Vec<Vec<f32>> = logits.to_vec2().unwrap();
    let right = logits.iter().zip(&actions).filter(|(l, &a)| (0..3).max_by(|&i, &j| l[i].total_cmp(&l[j])).unwrap() == a as usize).count();
    assert!(right as f64 > 0.9 * actions.len() as f64, "{right} of {} right", actions.len());
    let critic_after: Vec<_> = net.named_parameters().unwrap().into_iter().filter(|p| p.name.starts_with("critic")).collect();
    assert_eq!(critic_before, critic_after, "the critic is not part of the policy's objective");
}
