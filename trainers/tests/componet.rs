//! CompoNet over PPO's networks (`fame_trainers::componet`): its logits against a hand computation of the
//! paper's modules in plain f64 loops, its parameter counts, the training of the last module alone, and
//! the task switch and per-task views of the method.

use std::collections::BTreeMap;

use fame_envs::ObsRef;
use fame_trainers::columns::{column_prefix, column_view, grow_columns, Composition};
use fame_trainers::componet::positional_encoding;
use fame_trainers::ppo::PolicyNet;
use fame_trainers::rng::Rng;
use fame_trainers::{NamedParam, Ppo, PpoConfig, PpoNetwork};

fn componet_cfg(modules: usize, hidden: Vec<usize>) -> PpoConfig {
    PpoConfig {
        network: PpoNetwork::Mlp { hidden },
        n_envs: 2,
        n_steps: 16,
        total_steps: 1_000_000,
        columns: modules,
        composition: Composition::CompoNet,
        ..PpoConfig::cartpole()
    }
}

fn vec_obs(n: usize, d: usize, seed: u64) -> Vec<f32> {
    let mut r = Rng::new(seed);
    (0..n * d).map(|_| r.normal() as f32).collect()
}

/// `W x + b` of a named layer, in f64.
fn linear(p: &BTreeMap<String, NamedParam>, layer: &str, x: &[f64]) -> Vec<f64> {
    let (w, b) = (&p[&format!("{layer}.weight")], &p[&format!("{layer}.bias")]);
    let (out, inp) = (w.shape[0], w.shape[1]);
    assert_eq!(inp, x.len(), "{layer}");
    (0..out).map(|o| b.data[o] as f64 + (0..inp).map(|i| w.data[o * inp + i] as f64 * x[i]).sum::<f64>()).collect()
}

fn softmax(z: &[f64]) -> Vec<f64> {
    let m = z.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let e: Vec<f64> = z.iter().map(|v| (v - m).exp()).collect();
    let s: f64 = e.iter().sum();
    e.iter().map(|v| v / s).collect()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The two attention heads of module `pre` (k = `phi.len()` earlier modules), as the paper defines them, on
/// its encoding `h`: the output head's result `v` over `phi` (keys from the rows plus the positional
/// encoding, query from `h`, values the rows), and the internal policy's input `[x, h]`, `x` the input
/// head's result over `[phi; v]`.
fn heads_by_hand(p: &BTreeMap<String, NamedParam>, pre: &str, h: &[f64], phi: &[Vec<f64>], a: usize) -> (Vec<f64>, Vec<f64>) {
    let (k, d) = (phi.len(), p[&format!("{pre}att_out.query.weight")].shape[0]);
    let pe = positional_encoding(k + 1, a);
    let weights = |head: &str, rows: &[Vec<f64>]| -> Vec<f64> {
        let q = linear(p, &format!("{pre}{head}.query"), h);
        let scores: Vec<f64> = rows
            .iter()
            .enumerate()
            .map(|(r, row)| {
                let with_pe: Vec<f64> = row.iter().enumerate().map(|(c, v)| v + pe[r * a + c] as f64).collect();
                dot(&q, &linear(p, &format!("{pre}{head}.key"), &with_pe)) / (d as f64).sqrt()
            })
            .collect();
        softmax(&scores)
    };
    let w = weights("att_out", phi);
    let v: Vec<f64> = (0..a).map(|c| (0..k).map(|r| w[r] * phi[r][c]).sum()).collect();
    let mut phi_v = phi.to_vec();
    phi_v.push(v.clone());
    let u = weights("att_in", &phi_v);
    let values: Vec<Vec<f64>> = phi_v.iter().map(|r| linear(p, &format!("{pre}att_in.value"), r)).collect();
    let x: Vec<f64> = (0..d).map(|c| (0..=k).map(|r| u[r] * values[r][c]).sum()).collect();
    (v, x.iter().chain(h).copied().collect())
}

/// Module k's logits and value on one observation, as the paper defines them, from the parameters by name:
/// every module's encoder (the actor trunk, tanh), the earlier modules' probabilities Phi, the output head's
/// attention over Phi, the input head's over [Phi; v], the internal policy over [x, h], logits = v + z.
fn by_hand(p: &BTreeMap<String, NamedParam>, modules: usize, layers: usize, a: usize, obs: &[f64]) -> (Vec<f64>, f64) {
    let mut phi: Vec<Vec<f64>> = Vec::new();
    let mut out = (Vec::new(), 0.0);
    for k in 0..modules {
        let pre = column_prefix(k, modules);
        let trunk = |side: &str| {
            let mut h = obs.to_vec();
            for i in 1..=layers {
                h = linear(p, &format!("{pre}{side}_fc{i}"), &h).into_iter().map(f64::tanh).collect();
            }
            h
        };
        let h = trunk("actor");
        let relu = |v: Vec<f64>| v.into_iter().map(|x| x.max(0.0)).collect::<Vec<_>>();
        let logits = if k == 0 {
            linear(p, &format!("{pre}actor"), &relu(linear(p, &format!("{pre}policy_fc"), &h)))
        } else {
            let (v, xh) = heads_by_hand(p, &pre, &h, &phi, a);
            let z = linear(p, &format!("{pre}actor"), &relu(linear(p, &format!("{pre}policy_fc"), &xh)));
            z.iter().zip(&v).map(|(z, v)| z + v).collect()
        };
        if k + 1 == modules {
            out = (logits, linear(p, &format!("{pre}critic"), &trunk("critic"))[0]);
        } else {
            phi.push(softmax(&logits));
        }
    }
    out
}

#[test]
fn componet_logits_and_values_equal_the_papers_modules_computed_by_hand() {
    let (d, a) = (5usize, 3usize);
    for modules in [1, 2, 4] {
        let net = PolicyNet::composed(&PpoNetwork::Mlp { hidden: vec![6, 4] }, &[d], a, modules, Composition::CompoNet, &mut Rng::new(7), &candle_core::Device::Cpu).unwrap();
        // Larger weights than the initialisation's, so that the attention weights are far from uniform.
        let mut params = net.named_parameters().unwrap();
        let mut r = Rng::new(modules as u64);
        params.iter_mut().for_each(|q| q.data.iter_mut().for_each(|w| *w = r.normal() as f32));
        net.load_named_parameters(&params).unwrap();
        let by_name: BTreeMap<String, NamedParam> = params.into_iter().map(|q| (q.name.clone(), q)).collect();
        let n = 6;
        let obs = vec_obs(n, d, 3);
        let (logits, values) = net.forward(ObsRef::F32(&obs), n).unwrap();
        let (logits, values) = (logits.to_vec2::<f32>().unwrap(), values.to_vec1::<f32>().unwrap());
        for i in 0..n {
            let o: Vec<f64> = obs[i * d..(i + 1) * d].iter().map(|&x| x as f64).collect();
            let (want, v) = by_hand(&by_name, modules, 2, a, &o);
            for (g, w) in logits[i].iter().zip(&want) {
                assert!((*g as f64 - w).abs() <= 1e-4 * (1.0 + w.abs()), "{modules} modules, obs {i}: logits {:?} vs {want:?}", logits[i]);
            }
            assert!((values[i] as f64 - v).abs() <= 1e-4 * (1.0 + v.abs()), "{modules} modules, obs {i}: value {} vs {v}", values[i]);
        }
    }
    // The encoding of "Attention is all you need": row 1 of width 4 is (sin 1, cos 1, sin 0.01, cos 0.01);
    // an odd width's last column is 0.
    let pe = positional_encoding(2, 4);
    let want = [0.0, 1.0, 0.0, 1.0, 1f64.sin(), 1f64.cos(), 0.01f64.sin(), 0.01f64.cos()];
    assert!(pe.iter().zip(want).all(|(g, w)| (*g as f64 - w).abs() < 1e-7), "{pe:?}");
    assert_eq!(positional_encoding(3, 3)[6..], [2f32.sin(), 2f32.cos(), 0.0]);
}

/// Module 0 is the plain network with the internal policy's hidden layer; module k > 0 adds that layer over
/// `[x, h]` and five d x (d or A) projections, whatever k (the parameters grow linearly with the tasks).
#[test]
fn componet_parameter_counts_grow_by_one_module_per_task() {
    let (obs, a, hidden) = (4usize, 2usize, 64usize);
    let plain = Ppo::new(PpoConfig { n_envs: 2, n_steps: 16, ..PpoConfig::cartpole() }, &[obs], a, 1).unwrap().net().parameter_count();
    let count = |m: usize| Ppo::new(componet_cfg(m, vec![hidden, hidden]), &[obs], a, 1).unwrap().net().parameter_count();
    let first = plain + hidden * hidden + hidden;
    let module = plain + (2 * hidden * hidden + hidden) + 2 * (hidden * hidden + hidden) + 3 * (hidden * a + hidden);
    assert_eq!(count(1), first);
    assert_eq!(count(2), first + module);
    assert_eq!(count(4), first + 3 * module);
    // A Nature CNN module past the first: the plain network, the internal policy over [x, h], the heads.
    let cnn = |m: usize| {
        let cfg = PpoConfig { columns: m, composition: Composition::CompoNet, ..PpoConfig::paper() };
        Ppo::new(cfg, &[4, 84, 84], 6, 1).unwrap().net().parameter_count()
    };
    let cnn_plain = Ppo::new(PpoConfig::paper(), &[4, 84, 84], 6, 1).unwrap().net().parameter_count();
    assert_eq!(cnn(2) - cnn(1), cnn_plain + (512 * 1024 + 512) + 2 * (512 * 512 + 512) + 3 * (512 * 6 + 512));
}

fn fill_rollout(p: &mut Ppo, seed: u64) -> Vec<f32> {
    let (n, d) = (p.config().n_envs, p.obs_shape()[0]);
    let mut starts = vec![true; n];
    for t in 0..p.config().n_steps {
        let obs = vec_obs(n, d, seed + t as u64);
        let act = p.act(ObsRef::F32(&obs), n).unwrap();
        let rewards: Vec<f32> = (0..n).map(|e| ((obs[e * d] > 0.0) == (act.actions[e] == 0)) as u8 as f32).collect();
        p.store(ObsRef::F32(&obs), &starts, &act, &rewards).unwrap();
        starts = vec![t % 5 == 4; n];
    }
    vec_obs(n, d, seed + 1000)
}

/// PPO updates of a 3-module CompoNet change every parameter of the last module (attention heads
/// included; the keys' biases, which softmax ignores, are not checked) and no bit of the held ones; and the held modules matter: their policies reach the output.
#[test]
fn a_componet_trains_its_last_module_only() {
    let mut p = Ppo::new(componet_cfg(3, vec![64, 64]), &[4], 2, 3).unwrap();
    let before = p.parameters().unwrap();
    let last = fill_rollout(&mut p, 200);
    p.finish_rollout(ObsRef::F32(&last), &[false, false]).unwrap();
    for _ in 0..3 {
        p.optimise().unwrap();
    }
    let after = p.parameters().unwrap();
    for (b, a) in before.iter().zip(&after) {
        // A key's bias adds q . b to every score of a softmax, which does not change it: its gradient is 0
        // but for rounding, so it is not checked.
        if b.name.ends_with(".key.bias") {
            continue;
        }
        let held = b.name.starts_with("col");
        let same = b.data.iter().zip(&a.data).all(|(x, y)| x.to_bits() == y.to_bits());
        assert_eq!(same, held, "{}: {}", b.name, if held { "a held module moved" } else { "the last module did not train" });
    }
    for want in ["att_in.value.weight", "col1.att_out.key.bias", "policy_fc.weight", "col0.policy_fc.bias"] {
        assert!(after.iter().any(|q| q.name == want), "{want}");
    }
    assert!(!after.iter().any(|q| q.name.starts_with("col0.att_")), "module 0 has no attention heads");
    // Module 0's internal policy, scaled up: the output head carries its policy into the last module's logits.
    let obs = vec_obs(3, 4, 9);
    let (l0, v0) = p.logits_values(ObsRef::F32(&obs), 3).unwrap();
    let mut cut = after.clone();
    cut.iter_mut().filter(|q| q.name == "col0.actor.weight").for_each(|q| q.data.iter_mut().for_each(|w| *w *= 100.0));
    p.load_parameters(&cut).unwrap();
    let (l1, v1) = p.logits_values(ObsRef::F32(&obs), 3).unwrap();
    assert_ne!(l0, l1);
    assert_eq!(v0, v1, "the value is the last module's critic alone");
}

/// The method's task switch and views, by name as for ProgressiveNet: the stored CompoNet's last module
/// becomes the held `col{k}.*` of the grown one, the view of modules `0..=p` is the stored network of task p
/// and plays as it did, and a CompoNet card says so.
#[test]
fn growing_a_componet_and_viewing_a_module_keep_the_stored_networks() {
    let cfg = componet_cfg(2, vec![64, 64]);
    let two = Ppo::new(cfg.clone(), &[4], 2, 5).unwrap();
    let three = Ppo::new(PpoConfig { columns: 3, ..cfg.clone() }, &[4], 2, 6).unwrap();
    let grown = grow_columns(&two.parameters().unwrap(), &three.parameters().unwrap(), 2);
    let net = PolicyNet::from_parameters(&cfg.network, &[4], 2, (3, Composition::CompoNet), &grown).unwrap();
    let view = column_view(&net.named_parameters().unwrap(), 3, 1);
    let back = PolicyNet::from_parameters(&cfg.network, &[4], 2, (2, Composition::CompoNet), &view).unwrap();
    assert_eq!(back.named_parameters().unwrap(), two.parameters().unwrap(), "the view of module 1 is the stored network");
    let obs = vec_obs(4, 4, 1);
    let flat = |t: candle_core::Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(flat(back.forward(ObsRef::F32(&obs), 4).unwrap().0), two.logits_values(ObsRef::F32(&obs), 4).unwrap().0);
    let spec = serde_json::to_value(fame_trainers::Policy::spec(&net)).unwrap();
    assert_eq!((spec["columns"].as_u64(), spec["composition"].as_str()), (Some(3), Some("componet")), "{spec}");
    // A progressive network's parameters are not a CompoNet's.
    let progressive = Ppo::new(PpoConfig { composition: Composition::Progressive, ..cfg }, &[4], 2, 5).unwrap();
    let err = PolicyNet::from_parameters(&PpoNetwork::Mlp { hidden: vec![64, 64] }, &[4], 2, (2, Composition::CompoNet), &progressive.parameters().unwrap()).unwrap_err();
    assert!(err.contains("policy_fc"), "{err}");
}

// ---------------------------------------------------------------------------------------------------
// SAC: a CompoNet actor (the authors' Meta-World SAC).

use fame_trainers::sac::{bounded_log_std, SacTransition};
use fame_trainers::{Sac, SacConfig};

/// A CompoNet actor's mean and std of one observation, as the paper's modules over SAC's actor: module 0 the
/// plain actor's mean; module k > 0 the output head over the earlier means (keys from the means plus the
/// positional encoding, query from the observation) plus its internal policy (two ReLU layers over `[x,
/// obs]`, then `fc_mean`); the std from the last module's own `fc1`, `fc2`, `fc_logstd`.
fn sac_by_hand(p: &BTreeMap<String, NamedParam>, modules: usize, a: usize, obs: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let relu = |v: Vec<f64>| v.into_iter().map(|x| x.max(0.0)).collect::<Vec<_>>();
    let trunk = |pre: &str| relu(linear(p, &format!("{pre}fc2"), &relu(linear(p, &format!("{pre}fc1"), obs))));
    let mut phi: Vec<Vec<f64>> = Vec::new();
    for k in 0..modules {
        let pre = format!("actor.{}", column_prefix(k, modules));
        let mean = if k == 0 {
            linear(p, &format!("{pre}fc_mean"), &trunk(&pre))
        } else {
            let (v, xo) = heads_by_hand(p, &pre, obs, &phi, a);
            let hid = relu(linear(p, &format!("{pre}policy_fc2"), &relu(linear(p, &format!("{pre}policy_fc1"), &xo))));
            linear(p, &format!("{pre}fc_mean"), &hid).iter().zip(&v).map(|(z, v)| z + v).collect()
        };
        if k + 1 == modules {
            let std = linear(p, &format!("{pre}fc_logstd"), &trunk(&pre)).into_iter().map(|x| bounded_log_std(x, -5.0, 2.0).exp()).collect();
            return (mean, std);
        }
        phi.push(mean);
    }
    unreachable!("modules > 0")
}

/// Three SAC updates on a fixed batch of 16 random transitions.
fn three_updates(sac: &mut Sac, od: usize, a: usize) {
    let (next, obs) = (vec_obs(16, od, 6), vec_obs(16, od, 8));
    let acts: Vec<f32> = vec_obs(16, a, 7).iter().map(|x| x.tanh()).collect();
    let batch: Vec<SacTransition> = (0..16)
        .map(|i| SacTransition { obs: &obs[i * od..(i + 1) * od], action: &acts[i * a..(i + 1) * a], reward: (i % 3) as f32, next_obs: &next[i * od..(i + 1) * od], terminated: i % 5 == 0 })
        .collect();
    for _ in 0..3 {
        sac.update_on(&batch).unwrap();
    }
}

#[test]
fn a_sac_componet_actor_equals_the_papers_modules_by_hand_and_trains_its_last_module_only() {
    let (od, a) = (5usize, 3usize);
    let cfg = |modules: usize| SacConfig { hidden: 8, batch_size: 16, columns: modules, composition: Composition::CompoNet, ..SacConfig::paper() };
    // One module is the plain actor, draw for draw.
    assert_eq!(Sac::new(cfg(1), od, a, 2).unwrap().parameters().unwrap(), Sac::new(SacConfig { hidden: 8, batch_size: 16, ..SacConfig::paper() }, od, a, 2).unwrap().parameters().unwrap());
    for modules in [2, 3] {
        let mut sac = Sac::new(cfg(modules), od, a, 2).unwrap();
        let mut params = sac.parameters().unwrap();
        let mut r = Rng::new(modules as u64);
        params.iter_mut().filter(|q| q.name.starts_with("actor.")).for_each(|q| q.data.iter_mut().for_each(|w| *w = (r.normal() * 0.7) as f32));
        sac.load_parameters(&params).unwrap();
        let by_name: BTreeMap<String, NamedParam> = params.iter().map(|q| (q.name.clone(), q.clone())).collect();
        let n = 4;
        let obs = vec_obs(n, od, 5);
        let (mean, std) = sac.policy_batch(&obs, n).unwrap();
        for i in 0..n {
            let o: Vec<f64> = obs[i * od..(i + 1) * od].iter().map(|&x| x as f64).collect();
            let (wm, ws) = sac_by_hand(&by_name, modules, a, &o);
            for (g, w) in mean[i * a..(i + 1) * a].iter().zip(&wm).chain(std[i * a..(i + 1) * a].iter().zip(&ws)) {
                assert!((*g as f64 - w).abs() <= 1e-4 * (1.0 + w.abs()), "{modules} modules, obs {i}: {g} vs {w}");
            }
        }
        // Updates (through candle's autograd) move the last module, the critics and the temperature, never
        // a held module's bits.
        let before = sac.parameters().unwrap();
        three_updates(&mut sac, od, a);
        for (b, q) in before.iter().zip(sac.parameters().unwrap()) {
            // A key's bias adds the same q . b to every score of a softmax: its gradient is 0 but for
            // rounding (which Adam's normalisation can turn into steps), so it is not checked; and over one
            // earlier module the output head's softmax is 1 whatever its query and key.
            if b.name.ends_with(".key.bias") {
                continue;
            }
            let single = modules == 2 && b.name.starts_with("actor.att_out.");
            let held = b.name.starts_with("actor.col") || single;
            let same = b.data.iter().zip(&q.data).all(|(x, y)| x.to_bits() == y.to_bits());
            assert_eq!(same, held, "{modules} modules, {}: {}", b.name, if held { "a held module moved" } else { "did not train" });
        }
        let spec = serde_json::to_value(fame_trainers::Learner::checkpoint(&sac).unwrap().0).unwrap();
        assert_eq!((spec["kind"].as_str(), spec["columns"].as_u64(), spec["composition"].as_str()), (Some("sac"), Some(modules as u64), Some("componet")), "{spec}");
    }
}

/// ProgressiveNet over SAC's actor (as CompoNet's authors' Meta-World baseline): column k's `fc2` adds a
/// lateral adapter of every held column's `fc1` activations; by hand, its mean and std; updates move its own
/// column and adapters only.
#[test]
fn a_progressive_sac_actor_equals_its_columns_by_hand_and_trains_its_last_column_only() {
    let (od, a) = (5usize, 3usize);
    let cfg = SacConfig { hidden: 8, batch_size: 16, columns: 3, composition: Composition::Progressive, ..SacConfig::paper() };
    let mut sac = Sac::new(cfg, od, a, 4).unwrap();
    let mut params = sac.parameters().unwrap();
    let mut r = Rng::new(9);
    params.iter_mut().filter(|q| q.name.starts_with("actor.")).for_each(|q| q.data.iter_mut().for_each(|w| *w = (r.normal() * 0.7) as f32));
    sac.load_parameters(&params).unwrap();
    let p: BTreeMap<String, NamedParam> = params.iter().map(|q| (q.name.clone(), q.clone())).collect();
    let relu = |v: Vec<f64>| v.into_iter().map(|x| x.max(0.0)).collect::<Vec<_>>();
    let n = 4;
    let obs = vec_obs(n, od, 3);
    let (mean, std) = sac.policy_batch(&obs, n).unwrap();
    for i in 0..n {
        let o: Vec<f64> = obs[i * od..(i + 1) * od].iter().map(|&x| x as f64).collect();
        let h1 = |pre: &str| relu(linear(&p, &format!("{pre}fc1"), &o));
        let mut z2 = linear(&p, "actor.fc2", &h1("actor."));
        for j in 0..2 {
            let u = &p[&format!("actor.lateral{j}.fc2.weight")];
            let x = h1(&format!("actor.col{j}."));
            for (o, z) in z2.iter_mut().enumerate() {
                *z += (0..8).map(|c| u.data[o * 8 + c] as f64 * x[c]).sum::<f64>();
            }
        }
        let h2 = relu(z2);
        let wm = linear(&p, "actor.fc_mean", &h2);
        let ws: Vec<f64> = linear(&p, "actor.fc_logstd", &h2).into_iter().map(|x| bounded_log_std(x, -5.0, 2.0).exp()).collect();
        for (g, w) in mean[i * a..(i + 1) * a].iter().zip(&wm).chain(std[i * a..(i + 1) * a].iter().zip(&ws)) {
            assert!((*g as f64 - w).abs() <= 1e-4 * (1.0 + w.abs()), "obs {i}: {g} vs {w}");
        }
    }
    assert!(p.contains_key("actor.col1.lateral0.fc2.weight") && !p.contains_key("actor.col0.lateral0.fc2.weight"));
    let before = sac.parameters().unwrap();
    three_updates(&mut sac, od, a);
    for (b, q) in before.iter().zip(sac.parameters().unwrap()) {
        let held = b.name.starts_with("actor.col");
        let same = b.data.iter().zip(&q.data).all(|(x, y)| x.to_bits() == y.to_bits());
        assert_eq!(same, held, "{}: {}", b.name, if held { "a held column moved" } else { "did not train" });
    }
}
