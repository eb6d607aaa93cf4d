//! Meta integration and BC regularisation on hand-computed cases: the KL (MLE) and Q-L2 losses of a network
//! whose Q-values are known, equal weight per task, the BC term's KL value, and that integration fits a
//! buffer whose best action depends on the state.

use candle_core::Device;
use fame_trainers::fame::meta::{greedy_actions, integrate, objective, q_at, IntegrateConfig, MetaBatchSource, QDivergence};
use fame_trainers::rng::Rng;
use fame_trainers::{BcRegulariser, Dqn, DqnConfig, NamedParam, QNet, QNetConfig, Transition};

const CFG: QNetConfig = QNetConfig { height: 10, width: 10, channels: 4, conv_channels: 8, hidden: 32, actions: 3 };

/// Zero weights, `head.bias = bias`: Q(s, .) = bias for every state.
fn bias_net(bias: &[f32]) -> QNet {
    bias_net_of(bias, &CFG)
}

fn log_softmax(q: &[f64], tau: f64) -> Vec<f64> {
    let m = q.iter().cloned().fold(f64::MIN, f64::max);
    let z: f64 = q.iter().map(|x| ((x - m) / tau).exp()).sum();
    q.iter().map(|x| (x - m) / tau - z.ln()).collect()
}

#[test]
fn kl_and_q_l2_objectives_hand_computed_with_equal_task_weights() {
    let bias = [1.0f32, 2.0, 0.5];
    let net = bias_net(&bias);
    let obs = vec![0u8; 5 * CFG.obs_len()];
    // Task 0: actions 0, 1, 1; task 7: actions 2, 2 (two tasks, unequal sizes).
    let actions = [0u32, 1, 1, 2, 2];
    let tasks = [0u16, 0, 0, 7, 7];
    let ls = log_softmax(&[1.0, 2.0, 0.5], 2.0);
    let task0 = -(ls[0] + ls[1] + ls[1]) / 3.0;
    let task7 = -ls[2];
    let want = (task0 + task7) / 2.0;
    let data = MetaBatchSource { obs: &obs, actions: &actions, tasks: &tasks, targets: None };
    let got = objective(&net, &data, QDivergence::Kl { tau: 2.0 }).unwrap();
    assert!((got as f64 - want).abs() < 1e-5, "KL objective {got}, hand {want}");

    let targets = [0.0f32, 1.0, 3.0, 0.5, -0.5];
    let data = MetaBatchSource { targets: Some(&targets), ..data };
    // Q(s, a) = bias[a]: residuals 1, 1, -1 (task 0); 0, 1 (task 7).
    let want = ((1.0 + 1.0 + 1.0) / 3.0 + (0.0 + 1.0) / 2.0) / 2.0;
    let got = objective(&net, &data, QDivergence::QL2).unwrap();
    assert!((got as f64 - want).abs() < 1e-6, "Q-L2 objective {got}, hand {want}");
    assert_eq!(q_at(&net, &obs, &actions).unwrap(), vec![1.0, 2.0, 2.0, 0.5, 0.5]);

    // Q-L2 over all actions: targets per (sample, action); Q(s, .) = [1, 2, 0.5] everywhere.
    let all = [1.0f32, 2.0, 0.5, /**/ 0.0, 2.0, 0.5, /**/ 1.0, 2.0, 0.5, /**/ 1.0, 0.0, 0.5, /**/ 1.0, 2.0, 1.5];
    let data_all = MetaBatchSource { targets: Some(&all), ..data };
    // Task 0: squared residuals 0, 1, 0 over 9 values; task 7: 4 and 1 over 6 values.
    let want = (1.0 / 9.0 + 5.0 / 6.0) / 2.0;
    let got = objective(&net, &data_all, QDivergence::QL2All).unwrap();
    assert!((got as f64 - want).abs() < 1e-6, "Q-L2-all objective {got}, hand {want}");
    assert!(objective(&net, &data, QDivergence::QL2All).unwrap_err().contains("q-l2-all"));
    assert_eq!(greedy_actions(&net, &obs, 5).unwrap(), vec![1; 5]);
}

#[test]
fn bad_buffers_are_refused_with_a_reason() {
    let net = bias_net(&[0.0, 0.0, 0.0]);
    let obs = vec![0u8; 2 * CFG.obs_len()];
    let data = MetaBatchSource { obs: &obs, actions: &[0, 5], tasks: &[0, 0], targets: None };
    let e = objective(&net, &data, QDivergence::Kl { tau: 1.0 }).unwrap_err();
    assert!(e.contains("action 5 out of range"), "{e}");
    let data = MetaBatchSource { obs: &obs, actions: &[0, 1], tasks: &[0, 0], targets: None };
    let e = objective(&net, &data, QDivergence::QL2).unwrap_err();
    assert!(e.contains("needs a target"), "{e}");
    let data = MetaBatchSource { obs: &obs[1..], actions: &[0, 1], tasks: &[0, 0], targets: None };
    assert!(objective(&net, &data, QDivergence::Kl { tau: 1.0 }).is_err());
}

/// Two "tasks" whose observations differ in channel 0 or 1; the stored action is a function of the state.
fn planted_buffer(n: usize, seed: u64) -> (Vec<u8>, Vec<u32>, Vec<u16>) {
    let mut rng = Rng::new(seed);
    let (mut obs, mut actions, mut tasks) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..n {
        let task = (i % 2) as u16;
        let mut o = vec![0u8; CFG.obs_len()];
        let x = rng.below(10) as usize;
        let y = rng.below(10) as usize;
        o[(y * 10 + x) * 4 + task as usize] = 1;
        o[(rng.below(10) as usize * 10 + rng.below(10) as usize) * 4 + 3] = 1;
        // Task 0: left half -> 0, right half -> 1. Task 1: always 2.
        let a = if task == 0 { (x >= 5) as u32 } else { 2 };
        obs.extend(o);
        actions.push(a);
        tasks.push(task);
    }
    (obs, actions, tasks)
}

#[test]
fn kl_integration_fits_state_dependent_actions_deterministically() {
    let (obs, actions, tasks) = planted_buffer(512, 1);
    let data = MetaBatchSource { obs: &obs, actions: &actions, tasks: &tasks, targets: None };
    let cfg = IntegrateConfig { epochs: 30, batch_size: 64, batches_per_epoch: None, lr: 3e-3, lr_decay: 0.95, decay_every: 2, seed: 5 };
    let run = || {
        let net = QNet::new(CFG, &mut Rng::new(9), &Device::Cpu).unwrap();
        let report = integrate(&net, &data, QDivergence::Kl { tau: 1.0 }, &cfg).unwrap();
        (net, report)
    };
    let (net, report) = run();
    assert_eq!(report.updates, 30 * 8);
    assert_eq!(report.tasks, 2);
    assert!(report.loss_after < 0.25 * report.loss_before, "{report:?}");
    let greedy = greedy_actions(&net, &obs, actions.len()).unwrap();
    let correct = greedy.iter().zip(&actions).filter(|(a, b)| a == b).count();
    assert!(correct as f64 / actions.len() as f64 > 0.95, "{correct} of {}", actions.len());
    let (_, again) = run();
    assert_eq!(report.epoch_losses, again.epoch_losses, "same seed, same integration");
}

#[test]
fn q_l2_integration_regresses_to_targets() {
    let (obs, actions, tasks) = planted_buffer(256, 2);
    let targets: Vec<f32> = actions.iter().zip(&tasks).map(|(&a, &t)| a as f32 + 2.0 * t as f32).collect();
    let data = MetaBatchSource { obs: &obs, actions: &actions, tasks: &tasks, targets: Some(&targets) };
    let cfg = IntegrateConfig { epochs: 40, batch_size: 32, batches_per_epoch: None, lr: 3e-3, lr_decay: 1.0, decay_every: 1, seed: 0 };
    let net = QNet::new(CFG, &mut Rng::new(4), &Device::Cpu).unwrap();
    let report = integrate(&net, &data, QDivergence::QL2, &cfg).unwrap();
    assert!(report.loss_after < 0.05 && report.loss_after < 0.1 * report.loss_before, "{report:?}");
}

#[test]
fn bc_term_adds_lambda_times_the_softmax_kl() {
    let cfg = DqnConfig { lr: 1e-3, ..DqnConfig::minatar_original() };
    let mut dqn = Dqn::new(cfg, [10, 10, 4], 3, 0).unwrap();
    let student_bias = [0.0f32, 1.0, -1.0];
    let teacher_bias = [2.0f32, 0.0, 0.0];
    let mut p: Vec<NamedParam> = dqn.parameters().unwrap();
    for x in p.iter_mut() {
        x.data.iter_mut().for_each(|v| *v = 0.0);
        if x.name == "head.bias" {
            x.data.copy_from_slice(&student_bias);
        }
    }
    dqn.load_parameters(&p).unwrap();
    let obs = vec![0u8; 400];
    let batch = [Transition { obs: &obs, action: 1, reward: 0.5, next_obs: &obs, terminated: true }; 4];
    let td = dqn.loss_on(&batch).unwrap();
    let tau = 0.5;
    dqn.set_bc(Some(BcRegulariser { teacher: bias_net_of(&teacher_bias, dqn.net_config()), lambda: 0.7, tau, until_env_step: 10 })).unwrap();
    assert!(dqn.bc_active());
    let with_bc = dqn.loss_on(&batch).unwrap();
    let lp = log_softmax(&teacher_bias.map(|x| x as f64), tau as f64);
    let lq = log_softmax(&student_bias.map(|x| x as f64), tau as f64);
    let kl: f64 = lp.iter().zip(&lq).map(|(p, q)| p.exp() * (p - q)).sum();
    // TD (Huber, delta 1): Q(s, 1) = 1, y = 0.5 (terminated): 0.5 * 0.5^2.
    assert!((td - 0.125).abs() < 1e-6, "{td}");
    assert!(((with_bc - td) as f64 - 0.7 * kl).abs() < 1e-5, "BC adds {} , hand {}", with_bc - td, 0.7 * kl);
    // A teacher of another shape is refused.
    let other = QNetConfig { hidden: 16, ..*dqn.net_config() };
    let e = dqn.set_bc(Some(BcRegulariser { teacher: QNet::new(other, &mut Rng::new(1), &Device::Cpu).unwrap(), lambda: 1.0, tau: 1.0, until_env_step: 1 })).unwrap_err();
    assert!(e.contains("differs"), "{e}");
    // Past its last step the term is gone.
    dqn.set_bc(Some(BcRegulariser { teacher: bias_net_of(&teacher_bias, dqn.net_config()), lambda: 0.7, tau, until_env_step: 0 })).unwrap();
    assert!(!dqn.bc_active());
    assert!((dqn.loss_on(&batch).unwrap() - td).abs() < 1e-7);
}

fn bias_net_of(bias: &[f32], cfg: &QNetConfig) -> QNet {
    let net = QNet::new(*cfg, &mut Rng::new(0), &Device::Cpu).unwrap();
    let mut p = net.named_parameters().unwrap();
    for x in p.iter_mut() {
        x.data.iter_mut().for_each(|v| *v = 0.0);
        if x.name == "head.bias" {
            x.data.copy_from_slice(bias);
        }
    }
    net.load_named_parameters(&p).unwrap();
    net
}
