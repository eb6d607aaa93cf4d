//! The ONNX graph of a SAC actor, node for node the network of [`super::net::Actor`].

use fame_onnx::{Attribute, Dim, ElemType, Graph, Model, Node, Tensor, ValueInfo};

use super::net::Actor;
use crate::export::{merged, ExportError, BATCH, OBSERVATION, SAC_ACTION, SAC_MEAN, SAC_STD};
use crate::learner::NetSpec;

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
pub fn sac_actor_onnx(actor: &Actor, metadata: &[(String, String)]) -> Result<Model, ExportError> {
    let cfg = actor.spec();
    let (obs_dim, act_dim, hidden) = (cfg.obs_dim, cfg.act_dim, cfg.hidden);
    let params = actor.named_parameters()?;
    // The card's `network` entry of the actor (`sac-actor`, the kind of a SAC meta checkpoint).
    let network = NetSpec::SacActor(cfg).to_json();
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
        Node::new("Gemm", out, &[x, &format!("{name}.weight"), &format!("{name}.bias")], &[out]).with_attr(Attribute::int("transB", 1))
    };
    // A module's trunk: fc1 -> Relu -> fc2 -> Relu, values named `{v}h1`, `{v}h2`.
    let trunk = |nodes: &mut Vec<Node>, actor: &Actor, v: &str| {
        let p = &actor.prefix;
        nodes.push(gemm(&format!("{p}.fc1"), OBSERVATION, &format!("{v}h1_pre")));
        nodes.push(Node::new("Relu", &format!("{v}relu1"), &[&format!("{v}h1_pre")], &[&format!("{v}h1")]));
        nodes.push(gemm(&format!("{p}.fc2"), &format!("{v}h1"), &format!("{v}h2_pre")));
        nodes.push(Node::new("Relu", &format!("{v}relu2"), &[&format!("{v}h2_pre")], &[&format!("{v}h2")]));
    };
    let mut nodes = Vec::new();
    if actor.laterals.is_empty() {
        trunk(&mut nodes, actor, "");
    } else {
        // Progressive: fc2 of the last column plus a lateral Gemm (no bias) from every held column's fc1
        // activations, summed.
        let mut own = vec![];
        for (j, col) in actor.held.iter().chain(std::iter::once(actor)).enumerate() {
            let v = if j == actor.held.len() { String::new() } else { format!("c{j}_") };
            nodes.push(gemm(&format!("{}.fc1", col.prefix), OBSERVATION, &format!("{v}h1_pre")));
            nodes.push(Node::new("Relu", &format!("{v}relu1"), &[&format!("{v}h1_pre")], &[&format!("{v}h1")]));
            own.push(format!("{v}h1"));
        }
        nodes.push(gemm("actor.fc2", "h1", "fc2_out"));
        let mut sum = vec!["fc2_out".to_string()];
        for (j, h1) in own[..actor.held.len()].iter().enumerate() {
            let out = format!("lateral{j}_out");
            nodes.push(Node::new("Gemm", &out, &[h1, &format!("actor.lateral{j}.fc2.weight")], &[&out]).with_attr(Attribute::int("transB", 1)));
            sum.push(out);
        }
        nodes.push(Node::new("Sum", "h2_sum", &sum.iter().map(String::as_str).collect::<Vec<_>>(), &["h2_pre"]));
        nodes.push(Node::new("Relu", "relu2", &["h2_pre"], &["h2"]));
    }
    if actor.module.is_some() {
        // CompoNet: every module's mean in order, the held ones' stacked as the later ones' Phi
        // [batch, k, A]; the last module's is the actor's.
        g.initializers.push(Tensor::int64("axes1", &[1], vec![1])?);
        let mut consts = Vec::new();
        let mut phi: Option<String> = None;
        for (k, m) in actor.held.iter().chain(std::iter::once(actor)).enumerate() {
            let last = k == actor.held.len();
            let v = format!("m{k}_");
            let out = if last { SAC_MEAN.to_string() } else { format!("{v}mean") };
            match &m.module {
                None => {
                    trunk(&mut nodes, m, &v);
                    nodes.push(gemm(&format!("{}.fc_mean", m.prefix), &format!("{v}h2"), &out));
                }
                Some(module) => {
                    let read = phi.as_deref().map(|p| (p, k));
                    crate::componet::onnx_output(&mut nodes, &mut consts, &v, module, &format!("{}.fc_mean", m.prefix), (OBSERVATION, read), "axes1", &out);
                }
            }
            if !last {
                phi = Some(crate::componet::onnx_stack(&mut nodes, phi, &out, k, "axes1"));
            }
        }
        for (name, dims, data) in consts {
            g.initializers.push(Tensor::float(&name, &dims, data)?);
        }
    } else {
        nodes.push(gemm("actor.fc_mean", "h2", SAC_MEAN));
    }
    nodes.extend([
        gemm("actor.fc_logstd", "h2", "raw_log_std"),
        Node::new("Tanh", "log_std_tanh", &["raw_log_std"], &["t"]),
        Node::new("Add", "log_std_plus_one", &["t", "one"], &["t1"]),
        Node::new("Mul", "log_std_scale", &["t1", "log_std_half_range"], &["t2"]),
        Node::new("Add", "log_std_shift", &["t2", "log_std_min"], &["log_std"]),
        Node::new("Exp", "std", &["log_std"], &[SAC_STD]),
        Node::new("Tanh", "action", &[SAC_MEAN], &[SAC_ACTION]),
    ]);
    g.nodes = nodes;
    for (name, doc) in [(SAC_MEAN, "pre-tanh mean"), (SAC_STD, "std of the pre-tanh Gaussian"), (SAC_ACTION, "tanh(mean), the deterministic action")] {
        g.outputs.push(ValueInfo::new(name, ElemType::Float, vec![batch(), fixed(act_dim)]).with_doc_string(doc));
    }
    let mut model = Model::new(g).with_doc_string("fame SAC actor (fame-trainers, fame-onnx)");
    model.metadata = pairs;
    Ok(model)
}
