//! The Q-network's ONNX graph (the names and metadata keys every policy export shares: [`crate::export`]).
//! It takes HWC bytes, as the environment gives them:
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

use fame_onnx::{Attribute, Dim, ElemType, Graph, Model, Node, Tensor, ValueInfo};

use super::net::{QNet, QNetConfig};
use crate::export::{merged, ExportError, BATCH, GREEDY_ACTION, METADATA_KEYS, OBSERVATION, Q_VALUES};
use crate::learner::NetSpec;

/// The metadata pairs [`qnet_onnx`] writes for a network of shape `cfg` (keys [`METADATA_KEYS`];
/// `fame:network` the card's `network` entry, [`NetSpec::to_json`]).
pub fn qnet_metadata(cfg: &QNetConfig) -> Vec<(String, String)> {
    q_metadata("dqn", &NetSpec::QNet(*cfg), cfg)
}

/// The metadata pairs of a graph whose output is the Q-values of networks of shape `cfg`: `learner`'s,
/// its `network` described by `network` (a Q-network's, or PT-DQN's pair).
pub(crate) fn q_metadata(learner: &str, network: &NetSpec, cfg: &QNetConfig) -> Vec<(String, String)> {
    let values = [
        learner.to_string(),
        network.to_json(),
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

/// The ONNX model of `net` (the graph of the module documentation), with [`qnet_metadata`] followed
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
    add_network(&mut g, net, "", Q_VALUES)?;
    finish_q_graph(&mut g, &cfg);
    let mut model = Model::new(g).with_doc_string("fame DQN Q-network (fame-trainers, fame-onnx)");
    model.metadata = pairs;
    Ok(model)
}

/// Adds one Q-network to `g`: its parameters as initializers and its nodes from `obs_nchw` (the NCHW
/// floats of the observation; the first network added also adds the nodes that make them) to `q`,
/// every other name prefixed with `prefix`.
pub fn add_network(g: &mut Graph, net: &QNet, prefix: &str, q: &str) -> Result<(), ExportError> {
    for p in net.named_parameters()? {
        g.initializers.push(Tensor::float(&format!("{prefix}{}", p.name), &p.shape, p.data)?);
    }
    let n = |name: &str| format!("{prefix}{name}");
    let node = |op: &str, name: &str, inputs: &[String], outputs: &[String]| {
        Node::new(op, &n(name), &inputs.iter().map(String::as_str).collect::<Vec<_>>(), &outputs.iter().map(String::as_str).collect::<Vec<_>>())
    };
    if g.nodes.is_empty() {
        g.nodes.push(Node::new("Cast", "cast", &[OBSERVATION], &["obs_f32"]).with_attr(Attribute::int("to", ElemType::Float.code())));
        g.nodes.push(Node::new("Transpose", "to_nchw", &["obs_f32"], &["obs_nchw"]).with_attr(Attribute::ints("perm", &[0, 3, 1, 2])));
    }
    g.nodes.extend([
        node("Conv", "conv", &["obs_nchw".into(), n("conv.weight"), n("conv.bias")], &[n("conv_out")])
            .with_attr(Attribute::ints("kernel_shape", &[3, 3]))
            .with_attr(Attribute::ints("strides", &[1, 1]))
            .with_attr(Attribute::ints("pads", &[0, 0, 0, 0]))
            .with_attr(Attribute::ints("dilations", &[1, 1]))
            .with_attr(Attribute::int("group", 1)),
        node("Relu", "conv_relu", &[n("conv_out")], &[n("conv_act")]),
        node("Flatten", "flatten", &[n("conv_act")], &[n("flat")]).with_attr(Attribute::int("axis", 1)),
        node("Gemm", "fc", &[n("flat"), n("fc.weight"), n("fc.bias")], &[n("fc_out")]).with_attr(Attribute::int("transB", 1)),
        node("Relu", "fc_relu", &[n("fc_out")], &[n("hidden")]),
        node("Gemm", "head", &[n("hidden"), n("head.weight"), n("head.bias")], &[q.to_string()]).with_attr(Attribute::int("transB", 1)),
    ]);
    Ok(())
}

/// Completes a graph whose nodes compute `q_values`: the byte observation input, `greedy_action`
/// (ArgMax, the lowest index on ties), and both as outputs.
pub fn finish_q_graph(g: &mut Graph, cfg: &QNetConfig) {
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
    g.nodes.push(
        Node::new("ArgMax", "greedy", &[Q_VALUES], &[GREEDY_ACTION])
            .with_attr(Attribute::int("axis", 1))
            .with_attr(Attribute::int("keepdims", 0))
            .with_attr(Attribute::int("select_last_index", 0)),
    );
    g.outputs.push(
        ValueInfo::new(Q_VALUES, ElemType::Float, vec![batch(), fixed(cfg.actions)])
            .with_doc_string("Q(s, a) of every action"),
    );
    g.outputs.push(
        ValueInfo::new(GREEDY_ACTION, ElemType::Int64, vec![batch()])
            .with_doc_string("argmax over actions of q_values, lowest index on ties"),
    );
}
