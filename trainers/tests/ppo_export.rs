//! ONNX export of the PPO policy, checked from outside: onnx's full checker, and ONNX Runtime's logits,
//! values and greedy actions against candle's, for the Nature CNN (random bytes and frames recorded from
//! ALE Freeway) and for MLPs. The outside half runs with `$FAME_PYTHON` (default: the workspace's
//! `.venv/bin/python`, which has onnx, onnxruntime and ale_py).

use std::path::{Path, PathBuf};
use std::process::Command;

use fame_envs::{ActionRef, ObsRef};
use fame_trainers::export::{ExportError, METADATA_KEYS};
use fame_trainers::ppo::{ppo_policy_onnx, Composition};
use fame_trainers::rng::Rng;
use fame_trainers::{Ppo, PpoConfig};

fn python() -> PathBuf {
    if let Ok(p) = std::env::var("FAME_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python");
    assert!(venv.exists(), "the project's Python environment is missing ({}): run `scripts/setup.sh` first, or set FAME_PYTHON", venv.display());
    venv
}

const CHECK: &str = r#"
import json, sys
import numpy as np, onnx, onnxruntime as ort
ok = 0
for d in sys.argv[1:]:
    case = json.load(open(d + "/case.json"))
    n, shape, a, images = case["n"], case["obs_shape"], case["actions"], case["images"]
    m = onnx.load(d + "/model.onnx")
    onnx.checker.check_model(m, full_check=True)
    onnx.shape_inference.infer_shapes(m, strict_mode=True)
    assert m.ir_version == 8 and [(o.domain, o.version) for o in m.opset_import] == [("", 17)]
    g = m.graph
    inp = g.input[0]
    assert inp.name == "observation"
    assert inp.type.tensor_type.elem_type == (onnx.TensorProto.UINT8 if images else onnx.TensorProto.FLOAT)
    dims = [x.dim_param or x.dim_value for x in inp.type.tensor_type.shape.dim]
    assert dims == ["batch"] + shape, dims
    assert [o.name for o in g.output] == ["logits", "value", "greedy_action"]
    assert g.output[2].type.tensor_type.elem_type == onnx.TensorProto.INT64
    ops = [x.op_type for x in g.node]
    k, compo = case["columns"], case["componet"]
    if images:
        # Three convolutions per column, and (ProgressiveNet) a lateral one into conv2 and conv3 from every
        # earlier column.
        assert ops[:2] == ["Cast", "Div"] and ops.count("Conv") == 3 * k + (0 if compo else k * (k - 1)), ops
    if compo:
        # CompoNet: two attention softmaxes per module past the first, one per held module's probabilities.
        assert ops.count("Sum") == 0 and ops.count("Softmax") == 3 * (k - 1), ops
        net = json.loads(dict((p.key, p.value) for p in m.metadata_props)["fame:network"])
        assert (net["composition"], net.get("columns", 1)) == ("componet", k), net
    else:
        # A Sum per layer with laterals: conv2, conv3 and fc (the MLPs' hidden layers past the first) of
        # every later column, and the last column's two heads where they take laterals too.
        heads = 2 if case["head_laterals"] else 0
        assert ops.count("Sum") == (0 if k == 1 else (k - 1) * (3 if images else 2 * (len(case["hidden"]) - 1)) + heads), ops
        if k > 1 and not case["head_laterals"]:
            net = json.loads(dict((p.key, p.value) for p in m.metadata_props)["fame:network"])
            assert (net["composition"], net["columns"]) == ("progressive-trunk", k), net
    assert ops[-2:] == ["Squeeze", "ArgMax"], ops
    obs = np.fromfile(d + "/obs.bin", dtype=np.uint8 if images else "<f4").reshape([n] + shape)
    want = np.fromfile(d + "/expected.f32", dtype="<f4")
    wl, wv = want[: n * a].reshape(n, a), want[n * a :]
    s = ort.InferenceSession(d + "/model.onnx", providers=["CPUExecutionProvider"])
    logits, value, greedy = s.run(None, {"observation": obs})
    assert logits.shape == (n, a) and value.shape == (n,) and greedy.shape == (n,) and greedy.dtype == np.int64
    el, ev = float(np.abs(logits - wl).max()), float(np.abs(value - wv).max())
    assert el <= 1e-5 + 1e-4 * np.abs(wl).max(), f"{case['name']}: max |logits_ort - logits_candle| = {el}"
    assert ev <= 1e-5 + 1e-4 * np.abs(wv).max(), f"{case['name']}: max |value_ort - value_candle| = {ev}"
    assert (greedy == logits.argmax(1)).all()
    top2 = np.sort(wl, 1)[:, -2:]
    clear = top2[:, 1] - top2[:, 0] > 1e-4 * max(1.0, np.abs(wl).max())
    assert (greedy[clear] == wl.argmax(1)[clear]).all(), "greedy_action differs from candle"
    l1, v1, g1 = s.run(None, {"observation": obs[:1]})
    assert l1.shape == (1, a) and np.abs(l1[0] - logits[0]).max() <= 1e-5
    meta = dict(s.get_modelmeta().custom_metadata_map)
    assert meta == case["metadata"], (meta, case["metadata"])
    assert json.loads(meta["fame:observation_shape"]) == shape and int(meta["fame:actions"]) == a
    print(f"ppo onnx case {case['name']}: n={n} max_abs logits {el:.3g} value {ev:.3g} clear_argmax {int(clear.sum())}")
    ok += 1
print("PPO_ONNX_OK", ok)
"#;

fn run_check(dirs: &[PathBuf]) -> (bool, String) {
    let out = Command::new(python()).arg("-c").arg(CHECK).args(dirs).output().unwrap();
    (out.status.success(), format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)))
}

enum Obs {
    U8(Vec<u8>),
    F32(Vec<f32>),
}

impl Obs {
    fn as_ref(&self) -> ObsRef<'_> {
        match self {
            Obs::U8(x) => ObsRef::U8(x),
            Obs::F32(x) => ObsRef::F32(x),
        }
    }
    fn bytes(&self) -> Vec<u8> {
        match self {
            Obs::U8(x) => x.clone(),
            Obs::F32(x) => x.iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
    }
}

fn write_case(root: &Path, name: &str, ppo: &Ppo, obs: &Obs, n: usize, extra: &[(String, String)]) -> PathBuf {
    let dir = root.join(name);
    std::fs::create_dir_all(&dir).unwrap();
    let model = ppo_policy_onnx(ppo.net(), extra).unwrap();
    model.write(dir.join("model.onnx")).unwrap();
    std::fs::write(dir.join("obs.bin"), obs.bytes()).unwrap();
    let (logits, values) = ppo.logits_values(obs.as_ref(), n).unwrap();
    let expected: Vec<u8> = logits.iter().chain(&values).flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(dir.join("expected.f32"), expected).unwrap();
    let meta: serde_json::Map<String, serde_json::Value> = model.metadata.iter().map(|(k, v)| (k.clone(), v.clone().into())).collect();
    let case = serde_json::json!({
        "name": name, "n": n, "obs_shape": ppo.obs_shape(), "actions": ppo.actions(),
        "images": matches!(obs, Obs::U8(_)), "metadata": meta, "columns": ppo.net().columns(),
        "componet": ppo.net().composition() == Composition::CompoNet,
        "head_laterals": ppo.net().composition().head_laterals(),
        "hidden": match &ppo.config().network { fame_trainers::PpoNetwork::Mlp { hidden } => hidden.clone(), _ => vec![] },
    });
    std::fs::write(dir.join("case.json"), case.to_string()).unwrap();
    dir
}

fn random_bytes(n: usize, seed: u64) -> Vec<u8> {
    let mut r = Rng::new(seed);
    (0..n).map(|_| r.below(256) as u8).collect()
}

/// Scales the actor head (of every column: CompoNet's held modules' policies feed the last) so that logits
/// differ clearly (a fresh head has std 0.01).
fn spread_logits(ppo: &mut Ppo) {
    let mut p = ppo.parameters().unwrap();
    p.iter_mut().filter(|q| q.name.ends_with("actor.weight") && !q.name.contains("lateral")).for_each(|q| q.data.iter_mut().for_each(|w| *w *= 300.0));
    ppo.load_parameters(&p).unwrap();
}

/// `n` consecutive observations of `id` under random actions (reset at episode ends).
fn recorded_u8(id: &str, n: usize, seed: u64) -> Vec<u8> {
    let mut env = fame_envs::make(id).unwrap_or_else(|e| panic!("{e}"));
    env.reset(Some(seed)).unwrap();
    let k = match env.action_space() {
        fame_envs::Space::Discrete { n } => *n,
        other => panic!("{other}"),
    };
    let mut rng = Rng::new(seed);
    let mut out = Vec::new();
    for _ in 0..n {
        match env.observation() {
            ObsRef::U8(x) => out.extend_from_slice(x),
            ObsRef::F32(_) => panic!("{id}: float observations"),
        }
        let s = env.step(ActionRef::Discrete(rng.below(k) as i64)).unwrap();
        if s.terminated || s.truncated {
            env.reset(None).unwrap();
        }
    }
    out
}

fn pairs(p: &[(&str, &str)]) -> Vec<(String, String)> {
    p.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect()
}

#[test]
fn ppo_policies_match_onnx_runtime() {
    let tmp = tempfile::tempdir().unwrap();
    let mut dirs = Vec::new();
    let ol = 4 * 84 * 84;

    // Nature CNN on frames recorded from ALE Freeway (3 actions) and on random bytes.
    let id = "ale/Freeway?mode=0";
    let env = fame_envs::make(id).unwrap_or_else(|e| panic!("{e}"));
    let mut ppo = Ppo::for_env(PpoConfig::paper(), env.as_ref(), 1).unwrap();
    drop(env);
    assert_eq!((ppo.obs_shape(), ppo.actions()), ([4, 84, 84].as_slice(), 3));
    spread_logits(&mut ppo);
    let mut obs = recorded_u8(id, 24, 3);
    obs.extend(random_bytes(4 * ol, 4));
    dirs.push(write_case(tmp.path(), "cnn-freeway", &ppo, &Obs::U8(obs), 28, &pairs(&[("fame:task", id)])));

    // A fresh (unscaled) CNN with 6 actions on random bytes.
    let ppo = Ppo::new(PpoConfig::paper(), &[4, 84, 84], 6, 2).unwrap();
    dirs.push(write_case(tmp.path(), "cnn-fresh-6", &ppo, &Obs::U8(random_bytes(5 * ol, 5)), 5, &[]));

    // MLPs: CartPole-like (4 -> 2) and a wider one (39 -> 5, hidden 128 x 3).
    let mut r = Rng::new(6);
    let mut ppo = Ppo::new(PpoConfig::cartpole(), &[4], 2, 3).unwrap();
    spread_logits(&mut ppo);
    let obs: Vec<f32> = (0..16 * 4).map(|_| (r.normal() * 2.0) as f32).collect();
    dirs.push(write_case(tmp.path(), "mlp-cartpole", &ppo, &Obs::F32(obs), 16, &[]));
    let cfg = PpoConfig { network: fame_trainers::PpoNetwork::Mlp { hidden: vec![128, 128, 128] }, ..PpoConfig::cartpole() };
    let mut ppo = Ppo::new(cfg, &[39], 5, 4).unwrap();
    spread_logits(&mut ppo);
    let obs: Vec<f32> = (0..9 * 39).map(|_| (r.normal() * 3.0) as f32).collect();
    dirs.push(write_case(tmp.path(), "mlp-wide", &ppo, &Obs::F32(obs), 9, &pairs(&[("run", "test")])));

    // Progressive networks (ProgressiveNet) of three columns: the laterals from the earlier columns in the
    // graph as in candle.
    let mut ppo = Ppo::new(PpoConfig { columns: 3, ..PpoConfig::paper() }, &[4, 84, 84], 6, 8).unwrap();
    spread_logits(&mut ppo);
    dirs.push(write_case(tmp.path(), "cnn-progressive-3", &ppo, &Obs::U8(random_bytes(4 * ol, 9)), 4, &[]));
    let mut ppo = Ppo::new(PpoConfig { columns: 3, ..PpoConfig::cartpole() }, &[4], 2, 10).unwrap();
    spread_logits(&mut ppo);
    let obs: Vec<f32> = (0..16 * 4).map(|_| (r.normal() * 2.0) as f32).collect();
    dirs.push(write_case(tmp.path(), "mlp-progressive-3", &ppo, &Obs::F32(obs), 16, &[]));
    // The same with laterals into the trunk alone (the authors' Atari ProgressiveNet): each head reads its
    // own column.
    let trunk = |c: PpoConfig| PpoConfig { columns: 3, composition: Composition::ProgressiveTrunk, ..c };
    let mut ppo = Ppo::new(trunk(PpoConfig::paper()), &[4, 84, 84], 6, 14).unwrap();
    spread_logits(&mut ppo);
    dirs.push(write_case(tmp.path(), "cnn-progressive-trunk-3", &ppo, &Obs::U8(random_bytes(4 * ol, 15)), 4, &[]));
    let mut ppo = Ppo::new(trunk(PpoConfig::cartpole()), &[4], 2, 16).unwrap();
    spread_logits(&mut ppo);
    let obs: Vec<f32> = (0..16 * 4).map(|_| (r.normal() * 2.0) as f32).collect();
    dirs.push(write_case(tmp.path(), "mlp-progressive-trunk-3", &ppo, &Obs::F32(obs), 16, &[]));

    // CompoNets of one and three modules: the attention heads over the held modules' probabilities.
    for (m, seed) in [(1, 11), (3, 12)] {
        let cfg = PpoConfig { columns: m, composition: Composition::CompoNet, ..PpoConfig::paper() };
        let mut ppo = Ppo::new(cfg, &[4, 84, 84], 6, seed).unwrap();
        spread_logits(&mut ppo);
        dirs.push(write_case(tmp.path(), &format!("cnn-componet-{m}"), &ppo, &Obs::U8(random_bytes(3 * ol, seed)), 3, &[]));
    }
    let mut ppo = Ppo::new(PpoConfig { columns: 4, composition: Composition::CompoNet, ..PpoConfig::cartpole() }, &[4], 3, 13).unwrap();
    spread_logits(&mut ppo);
    let obs: Vec<f32> = (0..16 * 4).map(|_| (r.normal() * 2.0) as f32).collect();
    dirs.push(write_case(tmp.path(), "mlp-componet-4", &ppo, &Obs::F32(obs), 16, &[]));

    let (ok, text) = run_check(&dirs);
    assert!(ok && text.contains("PPO_ONNX_OK 11"), "{text}");
    eprint!("{text}");
}

#[test]
fn the_outside_check_rejects_logits_that_differ() {
    let tmp = tempfile::tempdir().unwrap();
    let mut ppo = Ppo::new(PpoConfig::cartpole(), &[4], 2, 3).unwrap();
    spread_logits(&mut ppo);
    let obs = Obs::F32((0..12).map(|i| i as f32 * 0.1).collect());
    let dir = write_case(tmp.path(), "shifted", &ppo, &obs, 3, &[]);
    let (mut l, v) = ppo.logits_values(obs.as_ref(), 3).unwrap();
    l[1] += 1e-2;
    std::fs::write(dir.join("expected.f32"), l.iter().chain(&v).flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>()).unwrap();
    let (ok, text) = run_check(&[dir]);
    assert!(!ok && text.contains("max |logits_ort - logits_candle|"), "{text}");
}

#[test]
fn metadata_describes_the_policy_and_refuses_duplicates() {
    let ppo = Ppo::new(PpoConfig::paper(), &[4, 84, 84], 6, 1).unwrap();
    let model = ppo_policy_onnx(ppo.net(), &pairs(&[("fame:task", "ale/SpaceInvaders?mode=3")])).unwrap();
    let keys: Vec<&str> = model.metadata.iter().map(|(k, _)| k.as_str()).collect();
    let mut want = METADATA_KEYS.to_vec();
    want.push("fame:task");
    assert_eq!(keys, want);
    let get = |k: &str| model.metadata.iter().find(|(key, _)| key == k).unwrap().1.clone();
    assert_eq!(get("fame:learner"), "ppo");
    assert_eq!(get("fame:observation_dtype"), "uint8");
    assert_eq!(get("fame:observation_shape"), "[4,84,84]");
    let net: serde_json::Value = serde_json::from_str(&get("fame:network")).unwrap();
    assert_eq!((net["kind"].as_str(), net["actions"].as_u64()), (Some("ppo-nature-cnn"), Some(6)));
    let outputs: serde_json::Value = serde_json::from_str(&get("fame:outputs")).unwrap();
    assert!(outputs["logits"].is_string() && outputs["value"].is_string() && outputs["greedy_action"].is_string());
    // Initializers: the checkpoint's names and values first.
    let params = ppo.parameters().unwrap();
    for (t, p) in model.graph.initializers.iter().zip(&params) {
        assert_eq!((&t.name, &t.dims), (&p.name, &p.shape));
        assert_eq!(t.data, fame_onnx::TensorData::Float(p.data.clone()));
    }
    let err = ppo_policy_onnx(ppo.net(), &pairs(&[("fame:learner", "dqn")])).unwrap_err();
    assert!(matches!(&err, ExportError::DuplicateMetadataKey(k) if k == "fame:learner"), "{err}");
    let mlp = Ppo::new(PpoConfig::cartpole(), &[4], 2, 1).unwrap();
    let m = ppo_policy_onnx(mlp.net(), &[]).unwrap();
    let dtype = m.metadata.iter().find(|(k, _)| k == "fame:observation_dtype").unwrap();
    assert_eq!(dtype.1, "float32");
}
