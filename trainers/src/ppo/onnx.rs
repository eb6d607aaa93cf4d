//! The ONNX graph of a PPO policy, node for node the network of [`super::net::PolicyNet`].

use fame_onnx::{Attribute, Dim, ElemType, Graph, Model, Node, Tensor, ValueInfo};

use super::config::PpoNetwork;
use super::net::PolicyNet;
use crate::conv::NATURE_CONVS;
use crate::columns::{column_prefix, Composition};
use crate::export::{merged, ExportError, BATCH, GREEDY_ACTION, OBSERVATION, PPO_LOGITS, PPO_VALUE};
use crate::learner::Policy;

/// ONNX graph of a PPO policy (`crate::ppo`), with the same conventions as [`crate::dqn::onnx::qnet_onnx`] (observation as the
/// environment gives it, symbolic batch axis, initializers named as the checkpoint, [`crate::export::METADATA_KEYS`] then
/// the caller's pairs; `fame:network` the card's `network` entry, [`crate::NetSpec::to_json`]):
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
pub fn ppo_policy_onnx(net: &PolicyNet, metadata: &[(String, String)]) -> Result<Model, ExportError> {
    let a = net.actions();
    let images = matches!(net.network(), PpoNetwork::NatureCnn);
    let shape = net.obs_shape().to_vec();
    let pairs = merged(
        vec![
            ("fame:learner".into(), "ppo".into()),
            ("fame:network".into(), net.spec().to_json()),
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
    g.doc_string = format!("PPO policy and value: {}", net.spec().to_json());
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
    // A progressive network's lateral adapter (no bias): a Gemm, or a convolution of the layer's kernel.
    let lateral_gemm = |weight: &str, x: &str, out: &str| Node::new("Gemm", out, &[x, weight], &[out]).with_attr(Attribute::int("transB", 1));
    let conv = |name: &str, inputs: &[&str], out: &str, k: usize, s: usize| {
        Node::new("Conv", name, inputs, &[out])
            .with_attr(Attribute::ints("kernel_shape", &[k as i64, k as i64]))
            .with_attr(Attribute::ints("strides", &[s as i64, s as i64]))
            .with_attr(Attribute::ints("pads", &[0, 0, 0, 0]))
            .with_attr(Attribute::ints("dilations", &[1, 1]))
            .with_attr(Attribute::int("group", 1))
    };
    // `own` plus the `laterals` outputs, into `out` (no Sum node without laterals: a one-column graph is
    // the plain network's, node for node).
    let sum = |nodes: &mut Vec<Node>, own: String, laterals: Vec<String>, out: &str| {
        if laterals.is_empty() {
            own
        } else {
            let inputs: Vec<&str> = std::iter::once(own.as_str()).chain(laterals.iter().map(String::as_str)).collect();
            nodes.push(Node::new("Sum", out, &inputs, &[out]));
            out.to_string()
        }
    };
    let columns = net.columns();
    let compo = net.composition() == Composition::CompoNet;
    let pre = |k: usize| column_prefix(k, columns);
    let mut nodes = Vec::new();
    // Per column: the names of its trunk activations (`acts[k][i]`: the input of trunk layer i + 1), its
    // features and its critic's.
    let mut acts: Vec<Vec<String>> = Vec::new();
    let mut critic_acts: Vec<Vec<String>> = Vec::new();
    let mut feats: Vec<(String, String)> = Vec::new();
    if images {
        g.inputs.push(
            ValueInfo::new(OBSERVATION, ElemType::Uint8, dims)
                .with_doc_string("observations as the environment gives them: CHW bytes (ALE: 4 stacked 84x84 grey frames)"),
        );
        g.initializers.push(Tensor::float("pixel_scale", &[], vec![255.0])?);
        nodes.push(Node::new("Cast", "cast", &[OBSERVATION], &["obs_f32"]).with_attr(Attribute::int("to", ElemType::Float.code())));
        nodes.push(Node::new("Div", "scale", &["obs_f32", "pixel_scale"], &["x0"]));
        for k in 0..columns {
            let p = pre(k);
            let lateral_cols = if compo { 0 } else { k };
            let mut x = "x0".to_string();
            let mut mine = Vec::new();
            for (i, &(_, kk, s)) in NATURE_CONVS.iter().enumerate() {
                let l = format!("{p}conv{}", i + 1);
                let y = format!("{p}c{}", i + 1);
                nodes.push(conv(&l, &[&x, &format!("{l}.weight"), &format!("{l}.bias")], &y, kk, s));
                let mut lats = Vec::new();
                if i > 0 {
                    for (j, earlier) in acts.iter().take(lateral_cols).enumerate() {
                        let out = format!("{p}lateral{j}.conv{}_out", i + 1);
                        nodes.push(conv(&out, &[&earlier[i - 1], &format!("{p}lateral{j}.conv{}.weight", i + 1)], &out, kk, s));
                        lats.push(out);
                    }
                }
                let z = sum(&mut nodes, y, lats, &format!("{p}s{}", i + 1));
                let a = format!("{p}x{}", i + 1);
                nodes.push(Node::new("Relu", &format!("{l}_relu"), &[&z], &[&a]));
                if i > 0 {
                    mine.push(x.clone());
                }
                x = a;
            }
            let flat = format!("{p}flat");
            nodes.push(Node::new("Flatten", &format!("{p}flatten"), &[&x], &[&flat]).with_attr(Attribute::int("axis", 1)));
            nodes.push(gemm(&format!("{p}fc"), &flat, &format!("{p}fc_out")));
            let lats: Vec<String> = acts
                .iter()
                .take(lateral_cols)
                .enumerate()
                .map(|(j, _)| {
                    let out = format!("{p}lateral{j}.fc_out");
                    nodes.push(lateral_gemm(&format!("{p}lateral{j}.fc.weight"), &format!("{}flat", pre(j)), &out));
                    out
                })
                .collect();
            let z = sum(&mut nodes, format!("{p}fc_out"), lats, &format!("{p}fc_sum"));
            let hidden = format!("{p}hidden");
            nodes.push(Node::new("Relu", &format!("{p}fc_relu"), &[&z], &[&hidden]));
            // Later columns' laterals convolve conv2's and conv3's inputs (`mine`) and read fc's as `flat`.
            acts.push(mine);
            critic_acts.push(Vec::new());
            feats.push((hidden.clone(), hidden));
        }
    } else {
        g.inputs.push(ValueInfo::new(OBSERVATION, ElemType::Float, dims).with_doc_string("observation vectors as the environment gives them"));
        let PpoNetwork::Mlp { hidden } = net.network() else { unreachable!() };
        for k in 0..columns {
            let p = pre(k);
            let lateral_cols = if compo { 0 } else { k };
            let mut last = [OBSERVATION.to_string(), OBSERVATION.to_string()];
            let mut ins: [Vec<String>; 2] = [Vec::new(), Vec::new()];
            for (side, prefix) in ["actor", "critic"].iter().enumerate() {
                for i in 1..=hidden.len() {
                    let l = format!("{p}{prefix}_fc{i}");
                    nodes.push(gemm(&l, &last[side].clone(), &format!("{l}_out")));
                    let mut lats = Vec::new();
                    if i > 1 {
                        let earlier = if side == 0 { &acts } else { &critic_acts };
                        for (j, e) in earlier.iter().take(lateral_cols).enumerate() {
                            let out = format!("{p}lateral{j}.{prefix}_fc{i}_out");
                            nodes.push(lateral_gemm(&format!("{p}lateral{j}.{prefix}_fc{i}.weight"), &e[i - 2], &out));
                            lats.push(out);
                        }
                        ins[side].push(last[side].clone());
                    }
                    let z = sum(&mut nodes, format!("{l}_out"), lats, &format!("{l}_sum"));
                    nodes.push(Node::new("Tanh", &format!("{l}_tanh"), &[&z], &[&format!("{l}_act")]));
                    last[side] = format!("{l}_act");
                }
            }
            let [a_ins, c_ins] = ins;
            acts.push(a_ins);
            critic_acts.push(c_ins);
            let [f, cf] = last;
            feats.push((f, cf));
        }
    }
    let (features, critic_features) = feats.last().cloned().expect("a network has a column");
    // The features the heads' laterals read (none for a CompoNet or a trunk-only progressive network).
    let earlier = if net.composition().head_laterals() { &feats[..columns - 1] } else { &feats[..0] };
    if compo {
        // CompoNet: every module's logits in order, each held module's probabilities stacked as the
        // later ones' Phi [batch, k, A]; the last module's logits are the policy's.
        let mut consts = Vec::new();
        let mut phi: Option<String> = None;
        for (k, (h, _)) in feats.iter().enumerate() {
            let p = pre(k);
            let module = net.columns[k].module.as_ref().expect("a CompoNet column is a module");
            let last = k + 1 == columns;
            let out = if last { PPO_LOGITS.to_string() } else { format!("{p}logits") };
            let read = phi.as_deref().map(|phi| (phi, k));
            crate::componet::onnx_output(&mut nodes, &mut consts, &p, module, &format!("{p}actor"), (h, read), "squeeze_axes", &out);
            if !last {
                let probs = format!("{p}probs");
                nodes.push(Node::new("Softmax", &probs, &[&out], &[&probs]).with_attr(Attribute::int("axis", 1)));
                phi = Some(crate::componet::onnx_stack(&mut nodes, phi, &probs, k, "squeeze_axes"));
            }
        }
        for (name, dims, data) in consts {
            g.initializers.push(Tensor::float(&name, &dims, data)?);
        }
    }
    // The heads of the last column, with its laterals from every earlier column's features where it has
    // them (else each head's Gemm writes its output itself, as the plain network's graph does); a
    // CompoNet's critic alone.
    for (head, input, out) in [("actor", &features, PPO_LOGITS), ("critic", &critic_features, "value_2d")] {
        if compo && head == "actor" {
            continue;
        }
        if earlier.is_empty() {
            nodes.push(gemm(head, input, out));
            continue;
        }
        let own = format!("{head}_out");
        nodes.push(gemm(head, input, &own));
        let mut inputs = vec![own];
        for (j, (f, cf)) in earlier.iter().enumerate() {
            let lat = format!("lateral{j}.{head}_out");
            nodes.push(lateral_gemm(&format!("lateral{j}.{head}.weight"), if head == "actor" { f } else { cf }, &lat));
            inputs.push(lat);
        }
        nodes.push(Node::new("Sum", &format!("{head}_sum"), &inputs.iter().map(String::as_str).collect::<Vec<_>>(), &[out]));
    }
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
