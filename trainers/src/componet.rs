//! CompoNet (Mikel Malagón, Josu Ceberio and Jose A. Lozano, "Self-Composing Policies for Scalable
//! Continual Reinforcement Learning", ICML 2024) over PPO's networks: one module per task, the earlier ones
//! held, each module reading the policies of the earlier ones on the same state through two attention heads.
//!
//! A module is a column of [`crate::ppo::PolicyNet`] (its own encoder, the PPO trunk, and its own critic)
//! with these layers beside it. Module k of a network of modules `0..=k`, on state s:
//!
//! ```text
//! h      = encoder_k(s)                                       (the trunk's features, width d)
//! Phi    = [pi_0(s); ...; pi_{k-1}(s)]                        (k x A: the earlier modules' probabilities)
//! E_r    = positional encoding of row r (width A; sin at even, cos at odd columns, base 10000)
//! output head:  w = softmax_r((Wq h + bq) . (Wk (Phi_r + E_r) + bk) / sqrt(d));   v = sum_r w_r Phi_r   (A)
//! Phi'   = [Phi; v]                                           ((k + 1) x A)
//! input head:   u = softmax_r((Wq' h + bq') . (Wk' (Phi'_r + E_r) + bk') / sqrt(d))
//!               x = sum_r u_r (Wv' Phi'_r + bv')              (d)
//! internal policy:  z = actor(relu(policy_fc([x, h])))        (A)
//! logits = v + z,    pi_k(s) = softmax(logits)
//! ```
//!
//! The first module has neither head: `logits = actor(relu(policy_fc(h)))`. The value is module k's
//! critic on its own encoder (or critic trunk). As in the authors' Atari and Meta-World code: attention
//! width and internal-policy width d (the trunk's), projections with biases and PyTorch's default `Linear`
//! initialisation, the internal policy orthogonal (gain sqrt 2, its output layer 0.01), every module's
//! encoder fresh. Implemented from the paper and these facts; no code of theirs is used.
//!
//! Parameter names: module k < last is `col{k}.*` as a progressive network's columns are, and the layers
//! here are `policy_fc`, `att_out.{query,key}` and `att_in.{query,key,value}` beside the trunk's, `actor`
//! and `critic`.

use candle_core::{Device, Result, Tensor, D};
use fame_onnx::{Attribute, Node};

use crate::layer::{Init, Layer};

/// The widths of a CompoNet module: its encoding `h` (the state as its encoder gives it), the attention's
/// and internal policy's width `d`, the outputs `a` (actions), and the internal policy's hidden layers.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Widths {
    pub input: usize,
    pub d: usize,
    pub a: usize,
    pub hidden_layers: usize,
}

/// A CompoNet module's layers beside its encoder and its output layer (PPO: the column's `actor`; SAC: the
/// actor's `fc_mean`), which the caller owns.
#[derive(Debug)]
pub(crate) struct ModuleLayers {
    /// The internal policy's hidden layers, ReLU after each, the first over `[x, h]` (the first module's
    /// over `h`): `policy_fc`, or `policy_fc1..` when there are several.
    pub policy: Vec<Layer>,
    /// The attention heads; `None` for the first module.
    pub heads: Option<Heads>,
}

#[derive(Debug)]
pub(crate) struct Heads {
    pub out_query: Layer,
    pub out_key: Layer,
    pub in_query: Layer,
    pub in_key: Layer,
    pub in_value: Layer,
}

impl Heads {
    fn layers(&self) -> [&Layer; 5] {
        [&self.out_query, &self.out_key, &self.in_query, &self.in_key, &self.in_value]
    }
}

impl ModuleLayers {
    /// The layers of module `k` (names prefixed by `prefix`): the internal policy orthogonal of `gain`
    /// with zero biases, the attention projections with PyTorch's default initialisation.
    pub fn new(prefix: &str, k: usize, w: Widths, gain: f64, init: &mut Init, dev: &Device) -> Result<Self> {
        let mut policy = Vec::with_capacity(w.hidden_layers);
        for i in 0..w.hidden_layers {
            let name = if w.hidden_layers == 1 { format!("{prefix}policy_fc") } else { format!("{prefix}policy_fc{}", i + 1) };
            let inputs = match (i, k) {
                (0, 0) => w.input,
                (0, _) => w.d + w.input,
                _ => w.d,
            };
            policy.push(Layer::new(&name, &[w.d, inputs], gain, init, dev)?);
        }
        let heads = if k == 0 {
            None
        } else {
            let mut l = |name: &str, fan_in: usize| Layer::torch_default(&format!("{prefix}{name}"), &[w.d, fan_in], init, dev);
            Some(Heads {
                out_query: l("att_out.query", w.input)?,
                out_key: l("att_out.key", w.a)?,
                in_query: l("att_in.query", w.input)?,
                in_key: l("att_in.key", w.a)?,
                in_value: l("att_in.value", w.a)?,
            })
        };
        Ok(ModuleLayers { policy, heads })
    }

    /// The layers in the order of the parameters.
    pub fn layers(&self) -> impl Iterator<Item = &Layer> {
        self.policy.iter().chain(self.heads.iter().flat_map(|h| h.layers()))
    }

    /// The module's output `(n, A)` (PPO: logits; SAC: the pre-tanh mean) from its encoding `h` `(n, input)`
    /// and the earlier modules' outputs `phi` `(n, k, A)` (`None` for the first module), `output` its output
    /// layer.
    pub fn output(&self, output: &dyn Fn(&Tensor) -> Result<Tensor>, h: &Tensor, phi: Option<&Tensor>) -> Result<Tensor> {
        let internal = |mut x: Tensor| -> Result<Tensor> {
            for l in &self.policy {
                x = l.linear(&x)?.relu()?;
            }
            output(&x)
        };
        let (Some(heads), Some(phi)) = (&self.heads, phi) else { return internal(h.clone()) };
        let (n, k, a) = phi.dims3()?;
        let d = heads.out_query.shape[0];
        let pe = Tensor::from_vec(positional_encoding(k + 1, a), (1, k + 1, a), h.device())?;
        let scale = (d as f64).sqrt();
        // Rows of `x` `(n, r, A)` through `layer`: `(n, r, d)`.
        let rows = |layer: &Layer, x: &Tensor| -> Result<Tensor> {
            let r = x.dim(1)?;
            layer.linear(&x.reshape((n * r, a))?)?.reshape((n, r, d))
        };
        // softmax_r(query(h) . key(x_r + E_r) / sqrt(d)), `(n, 1, r)`.
        let attend = |query: &Layer, key: &Layer, x: &Tensor| -> Result<Tensor> {
            let r = x.dim(1)?;
            let q = query.linear(h)?.unsqueeze(1)?;
            let keys = rows(key, &x.broadcast_add(&pe.narrow(1, 0, r)?)?)?;
            candle_nn::ops::softmax(&(q.matmul(&keys.transpose(1, 2)?.contiguous()?)? / scale)?, D::Minus1)
        };
        let v = attend(&heads.out_query, &heads.out_key, phi)?.matmul(phi)?;
        let phi_v = Tensor::cat(&[phi, &v], 1)?;
        let x = attend(&heads.in_query, &heads.in_key, &phi_v)?.matmul(&rows(&heads.in_value, &phi_v)?)?.squeeze(1)?;
        let z = internal(Tensor::cat(&[&x, h], 1)?)?;
        debug_assert_eq!(z.dims(), [n, a]);
        z + v.squeeze(1)?
    }
}

/// The sinusoidal positional encoding of "Attention is all you need" (base 10000), `rows x d` row-major:
/// `E[r, 2i] = sin(r / 10000^(2i/d))`, `E[r, 2i+1] = cos(...)` for `i < d / 2` (an odd `d`'s last column 0).
pub fn positional_encoding(rows: usize, d: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; rows * d];
    for r in 0..rows {
        for i in 0..d / 2 {
            let angle = r as f64 / 10_000f64.powf(2.0 * i as f64 / d as f64);
            out[r * d + 2 * i] = angle.sin() as f32;
            out[r * d + 2 * i + 1] = angle.cos() as f32;
        }
    }
    out
}

/// Stacks a held module's output `row` `(n, A)` (PPO: its probabilities; SAC: its mean) under the earlier
/// modules' `phi` `(n, k, A)`, cut from the graph: the next module's Phi `(n, k + 1, A)`. [`onnx_stack`] is
/// its twin in the ONNX graphs.
pub(crate) fn stack(phi: Option<Tensor>, row: &Tensor) -> Result<Tensor> {
    let row = row.detach().unsqueeze(1)?;
    match phi {
        None => Ok(row),
        Some(phi) => Tensor::cat(&[&phi, &row], 1),
    }
}

/// The ONNX nodes of a module's output, as [`ModuleLayers::output`] computes it: from its encoding `h`
/// (`[batch, input]`) and the earlier modules' outputs `phi` (`[batch, k, A]` and k; `None` for the first
/// module) into `out`, `output` the name of its output layer (Gemm of `{output}.weight` and `.bias`), the
/// module's own layers' initializers named as its parameters. Node and value names start with `prefix`.
/// Constants it needs are pushed to `consts` as `(name, dims, values)`: the positional encodings
/// `componet.pe{r}` `[1, r, A]` of r = k and k + 1 rows, and `componet.scale` (sqrt d). `axes1` names an
/// int64 `[1]` initializer (Unsqueeze/Squeeze axis 1).
pub(crate) fn onnx_output(
    nodes: &mut Vec<Node>,
    consts: &mut Vec<(String, Vec<usize>, Vec<f32>)>,
    prefix: &str,
    module: &ModuleLayers,
    output: &str,
    (h, phi): (&str, Option<(&str, usize)>),
    axes1: &str,
    out: &str,
) {
    let p = |s: &str| format!("{prefix}{s}");
    let gemm = |layer: &str, x: &str, y: &str| {
        Node::new("Gemm", y, &[x, &format!("{layer}.weight"), &format!("{layer}.bias")], &[y]).with_attr(Attribute::int("transB", 1))
    };
    let mut x = h.to_string();
    let mut head_out = None;
    if let (Some(heads), Some((phi, k))) = (&module.heads, phi) {
        let (d, a) = (heads.out_query.shape[0], heads.out_key.shape[1]);
        // The positional encoding of r rows, `[1, r, A]`, shared by the modules that need it.
        let mut pe = |r: usize| {
            let name = format!("componet.pe{r}");
            if !consts.iter().any(|c| c.0 == name) {
                consts.push((name.clone(), vec![1, r, a], positional_encoding(r, a)));
            }
            name
        };
        let (pe_out, pe_in) = (pe(k), pe(k + 1));
        if !consts.iter().any(|c| c.0 == "componet.scale") {
            consts.push(("componet.scale".into(), vec![], vec![(d as f64).sqrt() as f32]));
        }
        // Rows `x` [batch, r, A] through a projection: MatMul by the transposed weight, plus the bias.
        let project = |nodes: &mut Vec<Node>, layer: &Layer, x: &str, y: &str| {
            let wt = format!("{y}_wt");
            nodes.push(Node::new("Transpose", &wt, &[&format!("{}.weight", layer.name)], &[&wt]).with_attr(Attribute::ints("perm", &[1, 0])));
            let m = format!("{y}_mm");
            nodes.push(Node::new("MatMul", &m, &[x, &wt], &[&m]));
            nodes.push(Node::new("Add", y, &[&m, &format!("{}.bias", layer.name)], &[y]));
        };
        // softmax_r(query(h) . key(x_r + E_r) / sqrt(d)) into `w` [batch, 1, r].
        let attend = |nodes: &mut Vec<Node>, head: &str, (query, key): (&Layer, &Layer), x: &str, pe: &str, w: &str| {
            let v = |s: &str| p(&format!("{head}_{s}"));
            let (q, q3, xe, keys, kt, qk, scaled) = (v("q"), v("q3"), v("xe"), v("keys"), v("kt"), v("qk"), v("scaled"));
            nodes.push(gemm(&query.name, h, &q));
            nodes.push(Node::new("Unsqueeze", &q3, &[&q, axes1], &[&q3]));
            nodes.push(Node::new("Add", &xe, &[x, pe], &[&xe]));
            project(nodes, key, &xe, &keys);
            nodes.push(Node::new("Transpose", &kt, &[&keys], &[&kt]).with_attr(Attribute::ints("perm", &[0, 2, 1])));
            nodes.push(Node::new("MatMul", &qk, &[&q3, &kt], &[&qk]));
            nodes.push(Node::new("Div", &scaled, &[&qk, "componet.scale"], &[&scaled]));
            nodes.push(Node::new("Softmax", w, &[&scaled], &[w]).with_attr(Attribute::int("axis", -1)));
        };
        let (w_out, v3, phi_v, w_in, values, x3, xin, xh) =
            (p("att_out_w"), p("att_out_v"), p("att_in_phi"), p("att_in_w"), p("att_in_values"), p("att_in_x3"), p("att_in_x"), p("policy_in"));
        attend(nodes, "att_out", (&heads.out_query, &heads.out_key), phi, &pe_out, &w_out);
        nodes.push(Node::new("MatMul", &v3, &[&w_out, phi], &[&v3]));
        nodes.push(Node::new("Concat", &phi_v, &[phi, &v3], &[&phi_v]).with_attr(Attribute::int("axis", 1)));
        attend(nodes, "att_in", (&heads.in_query, &heads.in_key), &phi_v, &pe_in, &w_in);
        project(nodes, &heads.in_value, &phi_v, &values);
        nodes.push(Node::new("MatMul", &x3, &[&w_in, &values], &[&x3]));
        nodes.push(Node::new("Squeeze", &xin, &[&x3, axes1], &[&xin]));
        nodes.push(Node::new("Concat", &xh, &[&xin, h], &[&xh]).with_attr(Attribute::int("axis", 1)));
        x = xh;
        head_out = Some(v3);
    }
    for (i, l) in module.policy.iter().enumerate() {
        let (z, a) = (p(&format!("policy{i}_out")), p(&format!("policy{i}_relu")));
        nodes.push(gemm(&l.name, &x, &z));
        nodes.push(Node::new("Relu", &a, &[&z], &[&a]));
        x = a;
    }
    match head_out {
        None => nodes.push(gemm(output, &x, out)),
        Some(v3) => {
            let (z, v) = (p("internal_out"), p("att_out_v2"));
            nodes.push(gemm(output, &x, &z));
            nodes.push(Node::new("Squeeze", &v, &[&v3, axes1], &[&v]));
            nodes.push(Node::new("Add", out, &[&z, &v], &[out]));
        }
    }
}

/// Stacks module k's output `row` (`[batch, A]`) under the earlier modules' `phi` (`[batch, k, A]`; `None`
/// for k = 0), the next module's Phi: its name, `phi{k+1}`.
pub(crate) fn onnx_stack(nodes: &mut Vec<Node>, phi: Option<String>, row: &str, k: usize, axes1: &str) -> String {
    let (row3, stacked) = (format!("{row}_row"), format!("phi{}", k + 1));
    nodes.push(Node::new("Unsqueeze", &row3, &[row, axes1], &[&row3]));
    match phi {
        None => row3,
        Some(phi) => {
            nodes.push(Node::new("Concat", &stacked, &[&phi, &row3], &[&stacked]).with_attr(Attribute::int("axis", 1)));
            stacked
        }
    }
}
