//! ONNX export of the DQN Q-network (and of the SAC actor and the PPO policy, [`sac_actor_onnx`],
//! [`ppo_policy_onnx`]), so that a checkpoint runs in ONNX Runtime (`ort` in the evaluators,
//! `onnxruntime` in Python) without this project's code or candle.
//!
//! The exported graph takes the observation exactly as the environment gives it, HWC bytes, so a reader
//! needs no preprocessing of its own:
//!
//! ```text
//! observation uint8 [batch, H, W, C]
//!   -> Cast(float) -> Transpose(perm 0,3,1,2)        NHWC bytes to the NCHW floats the weights expect
//!   -> Conv(3x3, stride 1, no padding) + bias -> Relu
//!   -> Flatten(axis 1)                               NCHW order f * P + p, as the hidden layer's weight
//!   -> Gemm(transB) -> Relu -> Gemm(transB)          linear weights are (out, in), PyTorch's layout
//!   -> q_values float [batch, A]
//!   -> ArgMax(axis 1, keepdims 0) -> greedy_action int64 [batch]   (lowest index on ties)
//! ```
//!
//! The initializers carry the parameter names of [`QNet::named_parameters`] (`conv.weight`, ...), the
//! same as the safetensors checkpoint. Metadata (`metadata_props`, ONNX Runtime's `custom_metadata_map`)
//! describes the learner, the network, the observation and the outputs (keys in [`METADATA_KEYS`]), so
//! that a reader can check what it loaded; the caller adds its own pairs (task, run, step...).

use fame_onnx::{Attribute, Dim, ElemType, Graph, Model, Node, OnnxError, Tensor, ValueInfo};

use crate::nets::{QNet, QNetConfig};

/// Name of the graph input: `uint8 [batch, H, W, C]`.
pub const OBSERVATION: &str = "observation";
/// Name of the Q-value output: `float [batch, actions]`.
pub const Q_VALUES: &str = "q_values";
/// Name of the greedy-action output: `int64 [batch]`.
pub const GREEDY_ACTION: &str = "greedy_action";
/// Name of the symbolic batch dimension.
pub const BATCH: &str = "batch";

/// The metadata keys [`qnet_onnx`] always writes, in order.
pub const METADATA_KEYS: [&str; 7] = [
    "fame:learner",
    "fame:network",
    "fame:input",
    "fame:observation_shape",
    "fame:observation_dtype",
    "fame:actions",
    "fame:outputs",
];

/// Why an export failed.
#[derive(Debug)]
pub enum ExportError {
    /// Reading the parameters out of candle failed.
    Candle(candle_core::Error),
    /// The ONNX description was inconsistent (a parameter of the wrong length).
    Onnx(OnnxError),
    /// A metadata key was given twice, or clashes with one of [`METADATA_KEYS`]: ONNX readers keep only
    /// one value per key, so the file would say something the caller did not mean.
    DuplicateMetadataKey(String),
}

impl std::fmt::Display for ExportError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ExportError::Candle(e) => write!(f, "ONNX export: reading the network's parameters: {e}"),
            ExportError::Onnx(e) => write!(f, "ONNX export: {e}"),
            ExportError::DuplicateMetadataKey(k) => {
                write!(f, "ONNX export: metadata key `{k}` given twice (the export writes {METADATA_KEYS:?} itself)")
            }
        }
    }
}

impl std::error::Error for ExportError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ExportError::Candle(e) => Some(e),
            ExportError::Onnx(e) => Some(e),
            ExportError::DuplicateMetadataKey(_) => None,
        }
    }
}

impl From<candle_core::Error> for ExportError {
    fn from(e: candle_core::Error) -> Self {
        ExportError::Candle(e)
    }
}

impl From<OnnxError> for ExportError {
    fn from(e: OnnxError) -> Self {
        ExportError::Onnx(e)
    }
}

/// The network's shape as a JSON object of the [`QNetConfig`] fields (the value of `fame:network`).
pub fn qnet_config_json(cfg: &QNetConfig) -> String {
    format!(
        "{{\"height\":{},\"width\":{},\"channels\":{},\"conv_channels\":{},\"hidden\":{},\"actions\":{}}}",
        cfg.height, cfg.width, cfg.channels, cfg.conv_channels, cfg.hidden, cfg.actions
    )
}

/// The metadata pairs [`qnet_onnx`] writes for a network of shape `cfg` (keys [`METADATA_KEYS`]).
pub fn qnet_metadata(cfg: &QNetConfig) -> Vec<(String, String)> {
    let values = [
        "dqn".to_string(),
        qnet_config_json(cfg),
        OBSERVATION.to_string(),
        format!("[{},{},{}]", cfg.height, cfg.width, cfg.channels),
        "uint8".to_string(),
        cfg.actions.to_string(),
        format!(
            "{{\"{Q_VALUES}\":\"float32 [batch, {a}]: Q(s, a) of every action\",\
             \"{GREEDY_ACTION}\":\"int64 [batch]: argmax over actions of {Q_VALUES}, lowest index on ties\"}}",
            a = cfg.actions
        ),
    ];
    METADATA_KEYS.iter().zip(values).map(|(k, v)| (k.to_string(), v)).collect()
}

/// The ONNX model of `net` (see the module documentation for the graph), with [`qnet_metadata`] followed
/// by the caller's `metadata` pairs. Write it with [`Model::write`] (crash-safe) or take
/// [`Model::to_bytes`].
pub fn qnet_onnx(net: &QNet, metadata: &[(String, String)]) -> Result<Model, ExportError> {
    let cfg = *net.config();
    let pairs = merged(qnet_metadata(&cfg), metadata)?;

    let mut g = Graph::new("fame_dqn_qnet");
    g.doc_string = format!(
        "DQN Q-network: Conv 3x3 ({} -> {}) ReLU, Linear ({} -> {}) ReLU, Linear ({} -> {}); input HWC bytes",
        cfg.channels,
        cfg.conv_channels,
        cfg.flat(),
        cfg.hidden,
        cfg.hidden,
        cfg.actions
    );
    for p in net.named_parameters()? {
        g.initializers.push(Tensor::float(&p.name, &p.shape, p.data)?);
    }
    let batch = || Dim::symbolic(BATCH);
    let fixed = |n: usize| Dim::Fixed(n as u64);
    g.inputs.push(
        ValueInfo::new(
            OBSERVATION,
            ElemType::Uint8,
            vec![batch(), fixed(cfg.height), fixed(cfg.width), fixed(cfg.channels)],
        )
        .with_doc_string("observations as the environment gives them: HWC bytes (0/1 per channel for MinAtar)"),
    );
    g.nodes = vec![
        Node::new("Cast", "cast", &[OBSERVATION], &["obs_f32"]).with_attr(Attribute::int("to", ElemType::Float.code())),
        Node::new("Transpose", "to_nchw", &["obs_f32"], &["obs_nchw"]).with_attr(Attribute::ints("perm", &[0, 3, 1, 2])),
        Node::new("Conv", "conv", &["obs_nchw", "conv.weight", "conv.bias"], &["conv_out"])
            .with_attr(Attribute::ints("kernel_shape", &[3, 3]))
            .with_attr(Attribute::ints("strides", &[1, 1]))
            .with_attr(Attribute::ints("pads", &[0, 0, 0, 0]))
            .with_attr(Attribute::ints("dilations", &[1, 1]))
            .with_attr(Attribute::int("group", 1)),
        Node::new("Relu", "conv_relu", &["conv_out"], &["conv_act"]),
        Node::new("Flatten", "flatten", &["conv_act"], &["flat"]).with_attr(Attribute::int("axis", 1)),
        Node::new("Gemm", "fc", &["flat", "fc.weight", "fc.bias"], &["fc_out"]).with_attr(Attribute::int("transB", 1)),
        Node::new("Relu", "fc_relu", &["fc_out"], &["hidden"]),
        Node::new("Gemm", "head", &["hidden", "head.weight", "head.bias"], &[Q_VALUES])
            .with_attr(Attribute::int("transB", 1)),
        Node::new("ArgMax", "greedy", &[Q_VALUES], &[GREEDY_ACTION])
            .with_attr(Attribute::int("axis", 1))
            .with_attr(Attribute::int("keepdims", 0))
            .with_attr(Attribute::int("select_last_index", 0)),
    ];
    g.outputs.push(
        ValueInfo::new(Q_VALUES, ElemType::Float, vec![batch(), fixed(cfg.actions)])
            .with_doc_string("Q(s, a) of every action"),
    );
    g.outputs.push(
        ValueInfo::new(GREEDY_ACTION, ElemType::Int64, vec![batch()])
            .with_doc_string("argmax over actions of q_values, lowest index on ties"),
    );

    let mut model = Model::new(g).with_doc_string("fame DQN Q-network (fame-trainers, fame-onnx)");
    model.metadata = pairs;
    Ok(model)
}

/// The learner's own metadata followed by the caller's pairs; a key given twice is refused (ONNX readers
/// keep one value per key).
fn merged(mut pairs: Vec<(String, String)>, extra: &[(String, String)]) -> Result<Vec<(String, String)>, ExportError> {
    for (k, v) in extra {
        if pairs.iter().any(|(have, _)| have == k) {
            return Err(ExportError::DuplicateMetadataKey(k.clone()));
        }
        pairs.push((k.clone(), v.clone()));
    }
    Ok(pairs)
}

/// Names of the SAC actor graph's outputs: the pre-tanh Gaussian (what FAME-WD compares) and the
/// deterministic action `tanh(mean)`.
pub const SAC_MEAN: &str = "mean";
pub const SAC_STD: &str = "std";
pub const SAC_ACTION: &str = "action";

/// ONNX graph of a SAC actor (`crate::sac`):
///
/// ```text
/// observation float [batch, obs_dim]
///   -> Gemm(fc1) -> Relu -> Gemm(fc2) -> Relu
///   -> Gemm(fc_mean)                                   -> mean float [batch, A]   (pre-tanh)
///   -> Gemm(fc_logstd) -> Tanh -> +1 -> *half -> +min  -> Exp -> std float [batch, A]
///   mean -> Tanh                                       -> action float [batch, A] (deterministic)
/// ```
/// with `log_std = min + (max - min) / 2 * (tanh(x) + 1)`, the actor's bounded log-std.
pub fn sac_actor_onnx(actor: &crate::sac::Actor, metadata: &[(String, String)]) -> Result<Model, ExportError> {
    let cfg = actor.spec();
    let (obs_dim, act_dim, hidden) = (cfg.obs_dim, cfg.act_dim, cfg.hidden);
    let params = actor.named_parameters()?;
    let network = format!(
        "{{\"kind\":\"sac-actor\",\"obs_dim\":{obs_dim},\"act_dim\":{act_dim},\"hidden\":{hidden},\"log_std_min\":{},\"log_std_max\":{}}}",
        cfg.log_std_min, cfg.log_std_max
    );
    let pairs = merged(
        vec![
            ("fame:learner".into(), "sac".into()),
            ("fame:network".into(), network),
            ("fame:input".into(), OBSERVATION.into()),
            ("fame:observation_shape".into(), format!("[{obs_dim}]")),
            ("fame:observation_dtype".into(), "float32".into()),
            ("fame:actions".into(), act_dim.to_string()),
            ("fame:outputs".into(), format!("[\"{SAC_MEAN}\",\"{SAC_STD}\",\"{SAC_ACTION}\"]")),
        ],
        metadata,
    )?;
    let mut g = Graph::new("fame_sac_actor");
    g.doc_string = format!("SAC actor: {obs_dim} -> {hidden} -> {hidden} -> (mean, bounded log-std) x {act_dim}");
    for p in params {
        g.initializers.push(Tensor::float(&p.name, &p.shape, p.data)?);
    }
    let half = 0.5 * (cfg.log_std_max - cfg.log_std_min);
    g.initializers.push(Tensor::float("one", &[], vec![1.0])?);
    g.initializers.push(Tensor::float("log_std_half_range", &[], vec![half])?);
    g.initializers.push(Tensor::float("log_std_min", &[], vec![cfg.log_std_min])?);
    let batch = || Dim::symbolic(BATCH);
    let fixed = |n: usize| Dim::Fixed(n as u64);
    g.inputs.push(ValueInfo::new(OBSERVATION, ElemType::Float, vec![batch(), fixed(obs_dim)]));
    let gemm = |name: &str, x: &str, out: &str| {
        Node::new("Gemm", name, &[x, &format!("actor.{name}.weight"), &format!("actor.{name}.bias")], &[out])
            .with_attr(Attribute::int("transB", 1))
    };
    g.nodes = vec![
        gemm("fc1", OBSERVATION, "h1_pre"),
        Node::new("Relu", "relu1", &["h1_pre"], &["h1"]),
        gemm("fc2", "h1", "h2_pre"),
        Node::new("Relu", "relu2", &["h2_pre"], &["h2"]),
        gemm("fc_mean", "h2", SAC_MEAN),
        gemm("fc_logstd", "h2", "raw_log_std"),
        Node::new("Tanh", "log_std_tanh", &["raw_log_std"], &["t"]),
        Node::new("Add", "log_std_plus_one", &["t", "one"], &["t1"]),
        Node::new("Mul", "log_std_scale", &["t1", "log_std_half_range"], &["t2"]),
        Node::new("Add", "log_std_shift", &["t2", "log_std_min"], &["log_std"]),
        Node::new("Exp", "std", &["log_std"], &[SAC_STD]),
        Node::new("Tanh", "action", &[SAC_MEAN], &[SAC_ACTION]),
    ];
    for (name, doc) in [(SAC_MEAN, "pre-tanh mean"), (SAC_STD, "std of the pre-tanh Gaussian"), (SAC_ACTION, "tanh(mean), the deterministic action")] {
        g.outputs.push(ValueInfo::new(name, ElemType::Float, vec![batch(), fixed(act_dim)]).with_doc_string(doc));
    }
    let mut model = Model::new(g).with_doc_string("fame SAC actor (fame-trainers, fame-onnx)");
    model.metadata = pairs;
    Ok(model)
}

/// Names of the PPO policy graph's outputs (and [`GREEDY_ACTION`]).
pub const PPO_LOGITS: &str = "logits";
pub const PPO_VALUE: &str = "value";

/// The value of `fame:network` for a PPO network: its kind, observation shape, actions (and MLP widths).
pub fn ppo_network_json(net: &crate::ppo::PolicyNet) -> String {
    let shape = net.obs_shape().iter().map(|d| d.to_string()).collect::<Vec<_>>().join(",");
    match net.network() {
        crate::ppo::PpoNetwork::NatureCnn => {
            format!("{{\"kind\":\"nature-cnn\",\"obs_shape\":[{shape}],\"hidden\":{},\"actions\":{}}}", crate::ppo::NATURE_HIDDEN, net.actions())
        }
        crate::ppo::PpoNetwork::Mlp { hidden } => {
            let h = hidden.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(",");
            format!("{{\"kind\":\"mlp\",\"activation\":\"tanh\",\"obs_shape\":[{shape}],\"hidden\":[{h}],\"actions\":{}}}", net.actions())
        }
    }
}

/// ONNX graph of a PPO policy (`crate::ppo`), with the same conventions as [`qnet_onnx`] (observation as the
/// environment gives it, symbolic batch axis, initializers named as the checkpoint, [`METADATA_KEYS`] then
/// the caller's pairs):
///
/// ```text
/// Nature CNN: observation uint8 [batch, C, H, W] -> Cast(float) -> Div(255)
///   -> Conv(conv1, 8x8/4) -> Relu -> Conv(conv2, 4x4/2) -> Relu -> Conv(conv3, 3x3/1) -> Relu
///   -> Flatten(axis 1) -> Gemm(fc) -> Relu -> Gemm(actor)                 -> logits float [batch, A]
///                                          -> Gemm(critic) -> Squeeze(1)  -> value float [batch]
/// MLP: observation float [batch, d] -> [Gemm -> Tanh] x k -> Gemm(actor)  -> logits
///                                   -> [Gemm -> Tanh] x k -> Gemm(critic) -> Squeeze(1) -> value
/// logits -> ArgMax(axis 1, keepdims 0) -> greedy_action int64 [batch]   (lowest index on ties)
/// ```
pub fn ppo_policy_onnx(net: &crate::ppo::PolicyNet, metadata: &[(String, String)]) -> Result<Model, ExportError> {
    use crate::ppo::{PpoNetwork, NATURE_CONVS};
    let a = net.actions();
    let images = matches!(net.network(), PpoNetwork::NatureCnn);
    let shape = net.obs_shape().to_vec();
    let pairs = merged(
        vec![
            ("fame:learner".into(), "ppo".into()),
            ("fame:network".into(), ppo_network_json(net)),
            ("fame:input".into(), OBSERVATION.into()),
            ("fame:observation_shape".into(), format!("[{}]", shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(","))),
            ("fame:observation_dtype".into(), if images { "uint8" } else { "float32" }.into()),
            ("fame:actions".into(), a.to_string()),
            (
                "fame:outputs".into(),
                format!(
                    "{{\"{PPO_LOGITS}\":\"float32 [batch, {a}]: logits of the categorical policy\",\
                     \"{PPO_VALUE}\":\"float32 [batch]: the critic's state value\",\
                     \"{GREEDY_ACTION}\":\"int64 [batch]: argmax over actions of {PPO_LOGITS}, lowest index on ties\"}}"
                ),
            ),
        ],
        metadata,
    )?;
    let mut g = Graph::new("fame_ppo_policy");
    g.doc_string = format!("PPO policy and value: {}", ppo_network_json(net));
    for p in net.named_parameters()? {
        g.initializers.push(Tensor::float(&p.name, &p.shape, p.data)?);
    }
    g.initializers.push(Tensor::int64("squeeze_axes", &[1], vec![1])?);
    let batch = || Dim::symbolic(BATCH);
    let fixed = |n: usize| Dim::Fixed(n as u64);
    let mut dims = vec![batch()];
    dims.extend(shape.iter().map(|&d| fixed(d)));
    let gemm = |layer: &str, x: &str, out: &str| {
        Node::new("Gemm", layer, &[x, &format!("{layer}.weight"), &format!("{layer}.bias")], &[out]).with_attr(Attribute::int("transB", 1))
    };
    let mut nodes = Vec::new();
    let features: String;
    let critic_features: String;
    if images {
        g.inputs.push(
            ValueInfo::new(OBSERVATION, ElemType::Uint8, dims)
                .with_doc_string("observations as the environment gives them: CHW bytes (ALE: 4 stacked 84x84 grey frames)"),
        );
        g.initializers.push(Tensor::float("pixel_scale", &[], vec![255.0])?);
        nodes.push(Node::new("Cast", "cast", &[OBSERVATION], &["obs_f32"]).with_attr(Attribute::int("to", ElemType::Float.code())));
        nodes.push(Node::new("Div", "scale", &["obs_f32", "pixel_scale"], &["x0"]));
        for (i, &(_, k, s)) in NATURE_CONVS.iter().enumerate() {
            let (l, x, y) = (format!("conv{}", i + 1), format!("x{i}"), format!("c{}", i + 1));
            nodes.push(
                Node::new("Conv", &l, &[&x, &format!("{l}.weight"), &format!("{l}.bias")], &[&y])
                    .with_attr(Attribute::ints("kernel_shape", &[k as i64, k as i64]))
                    .with_attr(Attribute::ints("strides", &[s as i64, s as i64]))
                    .with_attr(Attribute::ints("pads", &[0, 0, 0, 0]))
                    .with_attr(Attribute::ints("dilations", &[1, 1]))
                    .with_attr(Attribute::int("group", 1)),
            );
            nodes.push(Node::new("Relu", &format!("{l}_relu"), &[&y], &[&format!("x{}", i + 1)]));
        }
        nodes.push(Node::new("Flatten", "flatten", &["x3"], &["flat"]).with_attr(Attribute::int("axis", 1)));
        nodes.push(gemm("fc", "flat", "fc_out"));
        nodes.push(Node::new("Relu", "fc_relu", &["fc_out"], &["hidden"]));
        features = "hidden".into();
        critic_features = "hidden".into();
    } else {
        g.inputs.push(ValueInfo::new(OBSERVATION, ElemType::Float, dims).with_doc_string("observation vectors as the environment gives them"));
        let PpoNetwork::Mlp { hidden } = net.network() else { unreachable!() };
        let mut last = [OBSERVATION.to_string(), OBSERVATION.to_string()];
        for (j, prefix) in ["actor", "critic"].iter().enumerate() {
            for i in 1..=hidden.len() {
                let l = format!("{prefix}_fc{i}");
                nodes.push(gemm(&l, &last[j].clone(), &format!("{l}_out")));
                nodes.push(Node::new("Tanh", &format!("{l}_tanh"), &[&format!("{l}_out")], &[&format!("{l}_act")]));
                last[j] = format!("{l}_act");
            }
        }
        let [f, cf] = last;
        features = f;
        critic_features = cf;
    }
    nodes.push(gemm("actor", &features, PPO_LOGITS));
    nodes.push(gemm("critic", &critic_features, "value_2d"));
    nodes.push(Node::new("Squeeze", "value_squeeze", &["value_2d", "squeeze_axes"], &[PPO_VALUE]));
    nodes.push(
        Node::new("ArgMax", "greedy", &[PPO_LOGITS], &[GREEDY_ACTION])
            .with_attr(Attribute::int("axis", 1))
            .with_attr(Attribute::int("keepdims", 0))
            .with_attr(Attribute::int("select_last_index", 0)),
    );
    g.nodes = nodes;
    g.outputs.push(ValueInfo::new(PPO_LOGITS, ElemType::Float, vec![batch(), fixed(a)]).with_doc_string("logits of the categorical policy"));
    g.outputs.push(ValueInfo::new(PPO_VALUE, ElemType::Float, vec![batch()]).with_doc_string("the critic's state value"));
    g.outputs.push(
        ValueInfo::new(GREEDY_ACTION, ElemType::Int64, vec![batch()]).with_doc_string("argmax over actions of logits, lowest index on ties"),
    );
    let mut model = Model::new(g).with_doc_string("fame PPO policy (fame-trainers, fame-onnx)");
    model.metadata = pairs;
    Ok(model)
}
