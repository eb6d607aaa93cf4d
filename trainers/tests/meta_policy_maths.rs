//! The meta actor's losses (FAME-KL, FAME-WD) against hand-computed values, the equal weight per task,
//! and integration fitting a planted teacher.

use fame_trainers::meta::IntegrateConfig;
use fame_trainers::meta_policy::{integrate_actor, objective, PolicyDivergence, PolicyMetaSource};
use fame_trainers::rng::Rng;
use fame_trainers::sac::{squashed_gaussian_log_prob_f64, Actor, ActorSpec};
use fame_trainers::NamedParam;

const SPEC: ActorSpec = ActorSpec { obs_dim: 1, act_dim: 1, hidden: 1, log_std_min: -5.0, log_std_max: 2.0 };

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
    let spec = ActorSpec { obs_dim: 6, act_dim: 2, hidden: 32, log_std_min: -5.0, log_std_max: 2.0 };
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
