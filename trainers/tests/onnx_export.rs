//! ONNX export of the DQN Q-network, checked from outside: the exported model must pass onnx's full
//! checker and give candle's Q-values (and their argmax) in ONNX Runtime, on random 0/1 observations and
//! on observations recorded from the native MinAtar games, for the paper network and the original
//! MinAtar network of every game. The outside half is `onnx_check.py`, run with `$FAME_PYTHON` (default:
//! the workspace's `.venv/bin/python`, which has onnx and onnxruntime).

use std::path::{Path, PathBuf};
use std::process::Command;

use fame_envs::{make, ActionRef, ObsRef, MINATAR_IDS};
use fame_trainers::export::{ExportError, METADATA_KEYS};
use fame_trainers::dqn::onnx::{qnet_metadata, qnet_onnx};
use fame_trainers::{Dqn, DqnConfig, Learner, Policy, PtDqn, PtDqnConfig, QNetConfig};

fn python() -> PathBuf {
    if let Ok(p) = std::env::var("FAME_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into())).join("../.venv/bin/python");
    assert!(
        venv.exists(),
        "the project's Python environment is missing ({}): run `scripts/setup.sh` first, or set FAME_PYTHON",
        venv.display()
    );
    venv
}

/// SplitMix64, for test data.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
}

/// `n` observations of `obs_len` bytes, each byte 1 with probability 1/4 (MinAtar's 0/1 planes).
fn random_obs(n: usize, obs_len: usize, seed: u64) -> Vec<u8> {
    let mut rng = Rng(seed);
    (0..n * obs_len).map(|_| rng.next().is_multiple_of(4) as u8).collect()
}

/// `n` consecutive observations of the native environment `id` under random actions (reset at episode
/// ends), with the environment's observation shape and number of actions.
fn recorded_obs(id: &str, n: usize, seed: u64) -> (Vec<u8>, Vec<usize>, usize) {
    let mut env = make(id).unwrap();
    let shape = match env.observation_space() {
        fame_envs::Space::Box { shape, .. } => shape.clone(),
        other => panic!("{id}: {other:?}"),
    };
    let actions = match env.action_space() {
        fame_envs::Space::Discrete { n } => *n as usize,
        other => panic!("{id}: {other:?}"),
    };
    env.reset(Some(seed)).unwrap();
    let mut rng = Rng(seed ^ 0xA5A5);
    let mut out = Vec::new();
    for _ in 0..n {
        match env.observation() {
            ObsRef::U8(b) => out.extend_from_slice(b),
            ObsRef::F32(_) => panic!("{id}: float observations"),
        }
        let step = env.step(ActionRef::Discrete((rng.next() % actions as u64) as i64)).unwrap();
        if step.terminated || step.truncated {
            env.reset(None).unwrap();
        }
    }
    (out, shape, actions)
}

/// A DQN learner whose replay buffer is tiny (only the network matters here).
fn learner(cfg: DqnConfig, shape: &[usize], actions: usize, seed: u64) -> Dqn {
    let cfg = DqnConfig { replay_capacity: 16, ..cfg };
    Dqn::new(cfg, [shape[0], shape[1], shape[2]], actions, seed).unwrap()
}

/// Writes one case directory for `onnx_check.py`: the exported model, the observations, candle's
/// Q-values and what the script must find.
fn write_case(root: &Path, name: &str, dqn: &Dqn, obs: &[u8], extra: &[(String, String)]) -> PathBuf {
    let n = obs.len() / dqn.net_config().obs_len();
    write_model_case(root, name, *dqn.net_config(), 1, &qnet_onnx(dqn.online(), extra).unwrap(), &dqn.q_values(obs, n).unwrap(), obs)
}

/// [`write_case`] of any model of Q-networks of shape `cfg` (`networks` of them, summed), with candle's
/// Q-values `q`.
fn write_model_case(root: &Path, name: &str, cfg: QNetConfig, networks: usize, model: &fame_onnx::Model, q: &[f32], obs: &[u8]) -> PathBuf {
    let n = obs.len() / cfg.obs_len();
    assert_eq!(n * cfg.obs_len(), obs.len());
    let dir = root.join(name);
    std::fs::create_dir_all(&dir).unwrap();
    model.write(dir.join("model.onnx")).unwrap();
    assert_eq!(q.len(), n * cfg.actions);
    std::fs::write(dir.join("obs.bin"), obs).unwrap();
    std::fs::write(dir.join("q.bin"), q.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>()).unwrap();
    let metadata: serde_json::Map<String, serde_json::Value> =
        model.metadata.iter().map(|(k, v)| (k.clone(), serde_json::Value::String(v.clone()))).collect();
    let case = serde_json::json!({
        "name": name,
        "n": n,
        "obs_shape": [cfg.height, cfg.width, cfg.channels],
        "actions": cfg.actions,
        "producer_version": fame_onnx::PRODUCER_VERSION,
        "metadata": metadata,
        "networks": networks,
    });
    std::fs::write(dir.join("case.json"), serde_json::to_vec_pretty(&case).unwrap()).unwrap();
    dir
}

/// Runs `onnx_check.py` on the case directories; fails the test with the script's output unless it
/// checked them all.
fn check_with_python(dirs: &[PathBuf]) {
    let script = std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into())).join("tests/onnx_check.py");
    let out = Command::new(python()).arg(&script).args(dirs).output().expect("running the Python interpreter");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "onnx_check.py failed ({}):\n{stdout}\n{stderr}", out.status);
    assert!(stdout.contains(&format!("ONNX_CHECK_OK {}", dirs.len())), "unexpected output:\n{stdout}\n{stderr}");
    eprint!("{stdout}");
}

fn pairs(p: &[(&str, &str)]) -> Vec<(String, String)> {
    p.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect()
}

#[test]
fn paper_network_matches_onnx_runtime_on_random_and_recorded_observations() {
    let tmp = tempfile::tempdir().unwrap();
    let mut dirs = Vec::new();

    // The paper's network on the shared 7-channel MinAtar observation, 6 actions.
    let dqn = learner(DqnConfig::paper(), &[10, 10, 7], 6, 7);
    assert_eq!((dqn.net_config().conv_channels, dqn.net_config().hidden), (32, 256));
    let (rec, shape, actions) = recorded_obs("minatar/breakout?obs=shared7", 40, 3);
    assert_eq!((shape.as_slice(), actions), ([10, 10, 7].as_slice(), 6));
    let mut obs = random_obs(24, 700, 1);
    obs.extend(&rec);
    let extra = pairs(&[("fame:task", "minatar/breakout?obs=shared7"), ("run", "onnx-test")]);
    dirs.push(write_case(tmp.path(), "paper-breakout-shared7", &dqn, &obs, &extra));

    // The paper's network on Seaquest's own observation: 10 channels, the full set of 6 actions.
    let (rec, shape, actions) = recorded_obs("minatar/seaquest", 48, 5);
    assert_eq!((shape.as_slice(), actions), ([10, 10, 10].as_slice(), 6));
    let dqn = learner(DqnConfig::paper(), &shape, actions, 8);
    dirs.push(write_case(tmp.path(), "paper-seaquest", &dqn, &rec, &[]));

    check_with_python(&dirs);
}

#[test]
fn minatar_network_matches_onnx_runtime_on_every_game() {
    let tmp = tempfile::tempdir().unwrap();
    let mut dirs = Vec::new();
    for (i, id) in MINATAR_IDS.iter().enumerate() {
        let id = format!("{id}?actions=minimal");
        let (mut obs, shape, actions) = recorded_obs(&id, 40, 10 + i as u64);
        if id.starts_with("minatar/breakout") {
            assert_eq!((shape.as_slice(), actions), ([10, 10, 4].as_slice(), 3), "breakout: 4 channels, 3 actions");
        }
        let dqn = learner(DqnConfig::minatar_original(), &shape, actions, 20 + i as u64);
        assert_eq!((dqn.net_config().conv_channels, dqn.net_config().hidden), (16, 128));
        obs.extend(random_obs(8, dqn.net_config().obs_len(), 30 + i as u64));
        let name = format!("minatar-{}", id.trim_start_matches("minatar/").split('?').next().unwrap());
        dirs.push(write_case(tmp.path(), &name, &dqn, &obs, &pairs(&[("fame:task", &id)])));
    }
    check_with_python(&dirs);
}

/// PT-DQN's model (two Q-networks on one cast of the observation, added) gives candle's `P + T` in ONNX
/// Runtime, after a consolidation has moved P away from its initial weights and decayed T.
#[test]
fn pt_dqn_sum_matches_onnx_runtime() {
    let tmp = tempfile::tempdir().unwrap();
    let (obs, shape, actions) = recorded_obs("minatar/breakout?obs=shared7", 64, 9);
    let cfg = PtDqnConfig { permanent_lr: 1e-3, consolidate_every: 64, ..PtDqnConfig::new(DqnConfig { batch_size: 16, learning_starts: 16, ..DqnConfig::paper() }) };
    let mut pt = PtDqn::new(cfg, [shape[0], shape[1], shape[2]], actions, 3).unwrap();
    let ol = shape.iter().product::<usize>();
    for i in 0..63 {
        pt.observe(&obs[i * ol..(i + 1) * ol], i % actions, 1.0, &obs[(i + 1) * ol..(i + 2) * ol], false).unwrap();
    }
    pt.observe(&obs[63 * ol..], 0, 0.0, &obs[63 * ol..], true).unwrap();
    assert_eq!(pt.consolidations().0, 1);
    let policy = pt.policy_net().unwrap();
    let model = policy.onnx(&pairs(&[("fame:task", "minatar/breakout?obs=shared7")])).unwrap();
    let get = |k: &str| model.metadata.iter().find(|(key, _)| key == k).map(|(_, v)| v.clone()).unwrap();
    assert_eq!(get("fame:learner"), "ptdqn");
    let q = policy.q_values(&obs, 64).unwrap();
    let spec_cfg = match Learner::policy_spec(&pt) {
        fame_trainers::NetSpec::PtQNet(c) => c,
        other => panic!("{other:?}"),
    };
    assert_eq!((spec_cfg.conv_channels, spec_cfg.hidden), (16, 128));
    check_with_python(&[write_model_case(tmp.path(), "ptdqn-breakout", spec_cfg, 2, &model, &q, &obs)]);
}

#[test]
fn metadata_describes_the_network_and_keeps_the_callers_pairs() {
    let dqn = learner(DqnConfig::minatar_original(), &[10, 10, 4], 3, 1);
    let model = qnet_onnx(dqn.online(), &pairs(&[("fame:task", "minatar/breakout"), ("seed", "1")])).unwrap();
    let keys: Vec<&str> = model.metadata.iter().map(|(k, _)| k.as_str()).collect();
    let mut want: Vec<&str> = METADATA_KEYS.to_vec();
    want.extend(["fame:task", "seed"]);
    assert_eq!(keys, want);
    let get = |k: &str| model.metadata.iter().find(|(key, _)| key == k).unwrap().1.clone();
    assert_eq!(get("fame:learner"), "dqn");
    assert_eq!(
        get("fame:network"),
        r#"{"kind":"minatar-qnet","height":10,"width":10,"channels":4,"conv_channels":16,"hidden":128,"actions":3}"#
    );
    let net: serde_json::Value = serde_json::from_str(&get("fame:network")).unwrap();
    assert_eq!(net["conv_channels"], 16);
    assert_eq!(get("fame:observation_shape"), "[10,10,4]");
    assert_eq!(get("fame:actions"), "3");
    let outputs: serde_json::Value = serde_json::from_str(&get("fame:outputs")).unwrap();
    assert!(outputs["q_values"].is_string() && outputs["greedy_action"].is_string(), "{outputs}");
    assert_eq!(model.metadata[..METADATA_KEYS.len()], qnet_metadata(dqn.net_config())[..]);
    // Initializers carry the checkpoint's parameter names and values.
    let params = dqn.parameters().unwrap();
    assert_eq!(model.graph.initializers.len(), params.len());
    for (t, p) in model.graph.initializers.iter().zip(&params) {
        assert_eq!((&t.name, &t.dims), (&p.name, &p.shape));
        assert_eq!(t.data, fame_onnx::TensorData::Float(p.data.clone()));
    }
}

#[test]
fn a_metadata_key_given_twice_is_refused() {
    let dqn = learner(DqnConfig::minatar_original(), &[10, 10, 4], 3, 1);
    let err = qnet_onnx(dqn.online(), &pairs(&[("fame:learner", "sac")])).unwrap_err();
    assert!(matches!(&err, ExportError::DuplicateMetadataKey(k) if k == "fame:learner"), "{err}");
    assert!(err.to_string().contains("`fame:learner`"), "{err}");
    let err = qnet_onnx(dqn.online(), &pairs(&[("a", "1"), ("a", "2")])).unwrap_err();
    assert!(matches!(&err, ExportError::DuplicateMetadataKey(k) if k == "a"), "{err}");
}

#[test]
fn written_model_is_complete_and_leaves_no_temporary_file() {
    let tmp = tempfile::tempdir().unwrap();
    let dqn = learner(DqnConfig::paper(), &[10, 10, 7], 6, 2);
    let model = qnet_onnx(dqn.online(), &[]).unwrap();
    let bytes = model.to_bytes();
    // The paper network's parameters alone are (32*7*9 + 32 + 256*2048 + 256 + 6*256 + 6) floats.
    let params = 32 * 7 * 9 + 32 + 256 * 2048 + 256 + 6 * 256 + 6;
    assert!(bytes.len() > 4 * params && bytes.len() < 4 * params + 8192, "{} bytes", bytes.len());
    let path = tmp.path().join("model.onnx");
    model.write(&path).unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), bytes);
    // Overwrite with another network: the file is replaced whole.
    let other = learner(DqnConfig::paper(), &[10, 10, 7], 6, 3);
    let model2 = qnet_onnx(other.online(), &[]).unwrap();
    model2.write(&path).unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), model2.to_bytes());
    assert_ne!(model2.to_bytes(), bytes);
    let names: Vec<String> =
        std::fs::read_dir(tmp.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert_eq!(names, vec!["model.onnx".to_string()], "temporary files left behind");
}

#[test]
fn writing_into_a_missing_directory_names_the_path() {
    let tmp = tempfile::tempdir().unwrap();
    let dqn = learner(DqnConfig::minatar_original(), &[10, 10, 4], 3, 1);
    let model = qnet_onnx(dqn.online(), &[]).unwrap();
    let path = tmp.path().join("checkpoints/fast/task=03/model.onnx");
    let err = model.write(&path).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains(&path.display().to_string()), "{msg}");
    assert!(matches!(err, fame_onnx::OnnxError::Write { .. }), "{err:?}");
    assert!(!tmp.path().join("checkpoints").exists());
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
}

#[test]
fn the_outside_check_rejects_q_values_that_differ() {
    // The check is not vacuous: candle's values shifted by 1e-3 in one entry must fail it.
    let tmp = tempfile::tempdir().unwrap();
    let dqn = learner(DqnConfig::minatar_original(), &[10, 10, 4], 3, 4);
    let obs = random_obs(4, dqn.net_config().obs_len(), 9);
    let dir = write_case(tmp.path(), "shifted", &dqn, &obs, &[]);
    let mut q = dqn.q_values(&obs, 4).unwrap();
    q[5] += 1e-3;
    std::fs::write(dir.join("q.bin"), q.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>()).unwrap();
    let script = std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into())).join("tests/onnx_check.py");
    let out = Command::new(python()).arg(&script).arg(&dir).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "a shifted Q-value passed the check");
    assert!(stderr.contains("max |q_ort - q_candle|"), "{stderr}");
}

/// The SAC actor's graph gives candle's (mean, std) and tanh(mean) in ONNX Runtime: the paper's actor, a
/// CompoNet actor of three modules (the held modules' means read through the attention heads) and a
/// progressive one of three columns.
#[test]
fn sac_actor_matches_onnx_runtime() {
    use fame_trainers::{SacConfig, Sac};
    sac_case(Sac::new(SacConfig::paper(), 39, 4, 3).unwrap(), 0);
    let cfg = SacConfig { columns: 3, composition: fame_trainers::columns::Composition::CompoNet, hidden: 64, ..SacConfig::paper() };
    let mut sac = Sac::new(cfg, 39, 4, 4).unwrap();
    // Means well apart, so that the attention weights differ from uniform.
    let mut p = sac.parameters().unwrap();
    p.iter_mut().filter(|q| q.name.ends_with("fc_mean.weight")).for_each(|q| q.data.iter_mut().for_each(|w| *w *= 5.0));
    sac.load_parameters(&p).unwrap();
    sac_case(sac, 3);
    // A progressive actor of three columns (ProgressiveNet): the laterals into fc2 as in candle.
    let cfg = SacConfig { columns: 3, hidden: 64, ..SacConfig::paper() };
    sac_case(Sac::new(cfg, 39, 4, 5).unwrap(), 0);
}

fn sac_case(sac: fame_trainers::Sac, modules: usize) {
    use fame_trainers::sac::sac_actor_onnx;
    let n = 9;
    let mut rng = Rng(11);
    // Observations spread wide, so some log-std pre-activations reach the bounds.
    let obs: Vec<f32> = (0..n * 39).map(|_| ((rng.next() >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 20.0).collect();
    let (mean, std) = sac.policy_batch(&obs, n).unwrap();
    let action: Vec<f32> = (0..n).flat_map(|i| sac.deterministic_action(&obs[i * 39..(i + 1) * 39]).unwrap()).collect();
    let dir = tempfile::tempdir().unwrap();
    sac_actor_onnx(sac.actor(), &pairs(&[("fame:task_name", "metaworld/reach")])).unwrap().write(dir.path().join("model.onnx")).unwrap();
    let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    std::fs::write(dir.path().join("obs.f32"), f32s(&obs)).unwrap();
    std::fs::write(dir.path().join("expected.f32"), f32s(&[mean, std, action].concat())).unwrap();
    let script = r#"
import sys, numpy as np, onnx, onnxruntime as ort
d = sys.argv[1]
m = onnx.load(d + "/model.onnx"); onnx.checker.check_model(m, full_check=True)
s = ort.InferenceSession(d + "/model.onnx", providers=["CPUExecutionProvider"])
obs = np.fromfile(d + "/obs.f32", dtype=np.float32).reshape(-1, 39)
mean, std, action = s.run(["mean", "std", "action"], {"observation": obs})
exp = np.fromfile(d + "/expected.f32", dtype=np.float32).reshape(3, -1, 4)
for name, got, want in zip(["mean", "std", "action"], [mean, std, action], exp):
    err = np.abs(got - want).max()
    assert err <= 1e-5 + 1e-5 * np.abs(want).max(), (name, err)
meta = s.get_modelmeta().custom_metadata_map
assert meta["fame:learner"] == "sac" and meta["fame:task_name"] == "metaworld/reach", meta
import json
net, k = json.loads(meta["fame:network"]), int(sys.argv[2])
# The card's vocabulary: a CompoNet of k modules is `composition` componet with `columns` k (1 left out).
assert net["kind"] == "sac-actor" and ((net.get("composition"), net.get("columns", 1)) == ("componet", k) if k else net.get("composition") != "componet"), meta
assert [x.op_type for x in m.graph.node].count("Softmax") == 2 * max(int(sys.argv[2]) - 1, 0)
assert std.min() >= np.exp(-5) * 0.999 and std.max() <= np.exp(2) * 1.001
print("SAC_ONNX_OK")
"#;
    let out = Command::new(python()).arg("-c").arg(script).arg(dir.path()).arg(modules.to_string()).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success() && text.contains("SAC_ONNX_OK"), "{modules} modules: {text}");
}
