//! PPO's policy and value network ([`PolicyNet`]): the Nature CNN or the MLPs of one column, or of a
//! column per task, ProgressiveNet's (lateral adapters) or CompoNet's (modules), the earlier ones held;
//! its forward pass through candle (the convolutions as patch products, [`crate::conv`]), its parameters by
//! name, and its checkpoint card ([`NetSpec`]).

use candle_core::{bail, DType, Device, Result, Tensor, Var, D};
use fame_envs::ObsRef;

use super::config::PpoNetwork;
use crate::columns::{column_prefix, Composition};
use crate::componet::{stack, ModuleLayers, Widths};
use crate::conv::{im2col_chw_u8, nature_sizes, ConstPatchesMatmul, Im2ColNhwc, NATURE_CONVS, NATURE_HIDDEN};
use crate::layer::{Init, Layer};
use crate::learner::NetSpec;
use crate::params::{load_params, NamedParam};
use crate::rng::Rng;

/// One column of the network: the whole PPO network of one task. A progressive network (Rusu et al. 2016,
/// [`PolicyNet::progressive`]) has one per task, each with lateral adapters from the earlier columns; a
/// CompoNet ([`crate::componet`]) one module per task, each a column with its module's layers.
#[derive(Debug)]
pub(super) struct Column {
    /// CNN: conv1, conv2, conv3, fc; MLP: the actor's hidden layers.
    trunk: Vec<Layer>,
    /// MLP only: the critic's hidden layers.
    critic_trunk: Vec<Layer>,
    actor: Layer,
    critic: Layer,
    /// `laterals[j]`: the adapters from column j, one into every trunk layer but the first and, as
    /// `composition` says, into the heads.
    laterals: Vec<Laterals>,
    /// A CompoNet module's internal policy and attention heads (its `actor` is the internal policy's output).
    pub(super) module: Option<ModuleLayers>,
}

/// A column's lateral adapters from one earlier column (weights without bias): `trunk[i]` reads that
/// column's input of trunk layer i + 1 and adds into this column's (for the CNN's conv2 and conv3 a
/// convolution of the layer's kernel and stride over its activations, for fc its flattened conv3); `heads`
/// read its features ([`Composition::Progressive`]; none with [`Composition::ProgressiveTrunk`]).
#[derive(Debug)]
struct Laterals {
    trunk: Vec<Layer>,
    critic_trunk: Vec<Layer>,
    heads: Option<HeadLaterals>,
}

/// The adapters from an earlier column's features into the actor and critic heads.
#[derive(Debug)]
struct HeadLaterals {
    actor: Layer,
    critic: Layer,
}

impl Column {
    /// Fresh column `k` whose parameter names start with `prefix` (`""` for the network's last column,
    /// `col{k}.` for an earlier one): with laterals from the `k` earlier columns (progressive), or as
    /// CompoNet's module k.
    fn new(
        network: &PpoNetwork,
        obs_shape: &[usize],
        actions: usize,
        prefix: &str,
        k: usize,
        composition: Composition,
        init: &mut Init,
        dev: &Device,
    ) -> std::result::Result<Self, String> {
        let earlier = if composition.has_laterals() { k } else { 0 };
        let e = |e: candle_core::Error| e.to_string();
        let sqrt2 = std::f64::consts::SQRT_2;
        // (name, weight shape, gain) of the trunks' layers, then the features' width.
        let (trunk, critic_trunk, feat): (Vec<(String, Vec<usize>)>, Vec<(String, Vec<usize>)>, usize) = match network {
            PpoNetwork::NatureCnn => {
                let [c, h, w] = obs_shape else {
                    return Err(format!("Nature CNN needs image observations (C, H, W), got shape {obs_shape:?}"));
                };
                let sizes = nature_sizes(*h, *w).ok_or_else(|| format!("Nature CNN: image {h}x{w} is too small (needs at least 36x36)"))?;
                let mut layers = Vec::new();
                let mut cin = *c;
                for (i, &(f, k, _)) in NATURE_CONVS.iter().enumerate() {
                    layers.push((format!("conv{}", i + 1), vec![f, cin, k, k]));
                    cin = f;
                }
                layers.push(("fc".into(), vec![NATURE_HIDDEN, cin * sizes[2].0 * sizes[2].1]));
                (layers, Vec::new(), NATURE_HIDDEN)
            }
            PpoNetwork::Mlp { hidden } => {
                let [d] = obs_shape else { return Err(format!("the MLP needs vector observations (d,), got shape {obs_shape:?}")) };
                let make = |prefix: &str| {
                    let ins = std::iter::once(*d).chain(hidden.iter().copied());
                    hidden.iter().zip(ins).enumerate().map(|(i, (&hd, inp))| (format!("{prefix}_fc{}", i + 1), vec![hd, inp])).collect::<Vec<_>>()
                };
                (make("actor"), make("critic"), *hidden.last().unwrap())
            }
        };
        let layers = |spec: &[(String, Vec<usize>)], init: &mut Init| -> std::result::Result<Vec<Layer>, String> {
            spec.iter().map(|(n, s)| Layer::new(&format!("{prefix}{n}"), s, sqrt2, init, dev).map_err(e)).collect()
        };
        let trunk_layers = layers(&trunk, init)?;
        let critic_layers = layers(&critic_trunk, init)?;
        let actor = Layer::new(&format!("{prefix}actor"), &[actions, feat], 0.01, init, dev).map_err(e)?;
        let critic = Layer::new(&format!("{prefix}critic"), &[1, feat], 1.0, init, dev).map_err(e)?;
        // Each adapter as the layer it adds into: its input width, its gain.
        let mut laterals = Vec::with_capacity(earlier);
        for j in 0..earlier {
            let lat = |spec: &[(String, Vec<usize>)], init: &mut Init| -> std::result::Result<Vec<Layer>, String> {
                spec[spec.len().min(1)..].iter().map(|(n, s)| Layer::lateral(&format!("{prefix}lateral{j}.{n}"), s, sqrt2, init, dev).map_err(e)).collect()
            };
            let (t, c) = (lat(&trunk, init)?, lat(&critic_trunk, init)?);
            let heads = if composition.head_laterals() {
                let actor = Layer::lateral(&format!("{prefix}lateral{j}.actor"), &[actions, feat], 0.01, init, dev).map_err(e)?;
                let critic = Layer::lateral(&format!("{prefix}lateral{j}.critic"), &[1, feat], 1.0, init, dev).map_err(e)?;
                Some(HeadLaterals { actor, critic })
            } else {
                None
            };
            laterals.push(Laterals { trunk: t, critic_trunk: c, heads });
        }
        let module = match composition {
            Composition::Progressive | Composition::ProgressiveTrunk => None,
            Composition::CompoNet => {
                let widths = Widths { input: feat, d: feat, a: actions, hidden_layers: 1 };
                Some(ModuleLayers::new(prefix, k, widths, sqrt2, init, dev).map_err(e)?)
            }
        };
        Ok(Column { trunk: trunk_layers, critic_trunk: critic_layers, actor, critic, laterals, module })
    }

    /// Its layers, a CompoNet module's, then its laterals' (the order of the parameters).
    fn layers<'a>(&'a self) -> impl Iterator<Item = &'a Layer> {
        let own = self.trunk.iter().chain(&self.critic_trunk).chain([&self.actor, &self.critic]);
        let module = self.module.iter().flat_map(|m| m.layers());
        let heads = |l: &'a Laterals| l.heads.iter().flat_map(|h| [&h.actor, &h.critic]);
        own.chain(module).chain(self.laterals.iter().flat_map(move |l| l.trunk.iter().chain(&l.critic_trunk).chain(heads(l))))
    }
}

/// What a column's forward pass leaves for the laterals of later columns: the input of every trunk layer
/// but the first (CNN: conv2's and conv3's patches, fc's flattened conv3), and the features the heads read.
struct ColumnActs {
    trunk_in: Vec<Tensor>,
    critic_in: Vec<Tensor>,
    features: Tensor,
    critic_features: Tensor,
}

impl ColumnActs {
    /// The same values cut from the graph: an earlier column is held, so nothing flows back into it.
    fn detach(self) -> ColumnActs {
        let d = |v: Vec<Tensor>| v.into_iter().map(|t| t.detach()).collect();
        ColumnActs { trunk_in: d(self.trunk_in), critic_in: d(self.critic_in), features: self.features.detach(), critic_features: self.critic_features.detach() }
    }
}

/// The policy and value network of a PPO learner; a progressive network when it has several columns.
#[derive(Debug)]
pub struct PolicyNet {
    network: PpoNetwork,
    pub(super) obs_shape: Vec<usize>,
    pub(super) actions: usize,
    /// One column per task of a progressive network or CompoNet (else one); the last is the one that
    /// trains, the earlier ones are held.
    pub(super) columns: Vec<Column>,
    composition: Composition,
}

impl PolicyNet {
    /// A fresh network for observations of `obs_shape` (`[C, H, W]` for the CNN, `[d]` for the MLP) and
    /// `actions` discrete actions.
    pub fn new(network: &PpoNetwork, obs_shape: &[usize], actions: usize, rng: &mut Rng, dev: &Device) -> std::result::Result<Self, String> {
        Self::progressive(network, obs_shape, actions, 1, rng, dev)
    }

    /// A progressive network (Rusu et al., "Progressive Neural Networks", 2016) of `columns` columns, each
    /// the network of [`PolicyNet::new`], column k with lateral adapters from columns 0..k into each of its
    /// layers but each trunk's first:
    ///
    /// ```text
    /// h_i^(k) = f(W_i^(k) h_{i-1}^(k) + b_i^(k) + sum_{j<k} U_i^(k:j) h_{i-1}^(j))      (heads: f = identity)
    /// ```
    ///
    /// The last column trains ([`PolicyNet::vars`]); the earlier ones are held, their activations cut from
    /// the graph. Parameters of column k < last are named `col{k}.<name>`, its adapters from column j
    /// `col{k}.lateral{j}.<layer>.weight`; the last column's are the plain network's names and
    /// `lateral{j}.<layer>.weight`. Adapters start as the layer they add into (orthogonal, the layer's gain).
    /// One column is exactly [`PolicyNet::new`]'s network (the same draws).
    pub fn progressive(network: &PpoNetwork, obs_shape: &[usize], actions: usize, columns: usize, rng: &mut Rng, dev: &Device) -> std::result::Result<Self, String> {
        Self::composed(network, obs_shape, actions, columns, Composition::Progressive, rng, dev)
    }

    /// A network of `columns` columns composed as `composition`: [`PolicyNet::progressive`], or a CompoNet
    /// of that many modules ([`crate::componet`]), module k drawn after modules `0..k`.
    pub fn composed(
        network: &PpoNetwork,
        obs_shape: &[usize],
        actions: usize,
        columns: usize,
        composition: Composition,
        rng: &mut Rng,
        dev: &Device,
    ) -> std::result::Result<Self, String> {
        Self::build(network, obs_shape, actions, columns, composition, &mut Init::Draw(rng), dev)
    }

    fn build(
        network: &PpoNetwork,
        obs_shape: &[usize],
        actions: usize,
        columns: usize,
        composition: Composition,
        init: &mut Init,
        dev: &Device,
    ) -> std::result::Result<Self, String> {
        if actions == 0 {
            return Err("PPO network: zero actions".into());
        }
        if columns == 0 {
            return Err("PPO network: zero columns".into());
        }
        let cols = (0..columns)
            .map(|k| Column::new(network, obs_shape, actions, &column_prefix(k, columns), k, composition, init, dev))
            .collect::<std::result::Result<Vec<_>, String>>()?;
        Ok(PolicyNet { network: network.clone(), obs_shape: obs_shape.to_vec(), actions, columns: cols, composition })
    }

    /// A fresh network of this one's shape (weights drawn from `rng`).
    pub fn like(&self, rng: &mut Rng) -> std::result::Result<Self, String> {
        Self::composed(&self.network, &self.obs_shape, self.actions, self.columns.len(), self.composition, rng, self.current().actor.w.device())
    }

    /// Whether it is the plain network: one column, no CompoNet module.
    pub fn is_plain(&self) -> bool {
        self.columns.len() == 1 && self.composition.has_laterals()
    }

    pub fn composition(&self) -> Composition {
        self.composition
    }

    fn current(&self) -> &Column {
        self.columns.last().expect("a network has a column")
    }

    /// What the network is, as its checkpoint card records it.
    pub fn net_spec(&self) -> NetSpec {
        let (obs_shape, actions, columns, composition) = (self.obs_shape.clone(), self.actions, self.columns.len(), self.composition);
        match &self.network {
            PpoNetwork::NatureCnn => NetSpec::PpoNatureCnn { obs_shape, hidden: NATURE_HIDDEN, actions, columns, composition },
            PpoNetwork::Mlp { hidden } => NetSpec::PpoMlp { activation: "tanh".into(), obs_shape, hidden: hidden.clone(), actions, columns, composition },
        }
    }

    /// A network of the given shape with the given parameters (names of [`PolicyNet::parameter_shapes`]).
    pub fn from_parameters(
        network: &PpoNetwork,
        obs_shape: &[usize],
        actions: usize,
        (columns, composition): (usize, Composition),
        params: &[NamedParam],
    ) -> std::result::Result<Self, String> {
        let net = PolicyNet::build(network, obs_shape, actions, columns, composition, &mut Init::Zeros, &Device::Cpu)?;
        net.load_named_parameters(params)?;
        Ok(net)
    }

    pub fn network(&self) -> &PpoNetwork {
        &self.network
    }
    pub fn obs_shape(&self) -> &[usize] {
        &self.obs_shape
    }
    pub fn obs_len(&self) -> usize {
        self.obs_shape.iter().product()
    }
    pub fn actions(&self) -> usize {
        self.actions
    }
    /// Width of the features the heads read: the Nature CNN's hidden layer, the MLP's last.
    pub fn feature_width(&self) -> usize {
        match &self.network {
            PpoNetwork::NatureCnn => NATURE_HIDDEN,
            PpoNetwork::Mlp { hidden } => *hidden.last().expect("validated: the MLP has hidden layers"),
        }
    }

    /// Columns: 1, or a progressive network's or CompoNet's tasks so far.
    pub fn columns(&self) -> usize {
        self.columns.len()
    }

    /// Every layer: the last column's (with its laterals) first, then the earlier columns' in order.
    fn layers(&self) -> impl Iterator<Item = &Layer> {
        let (last, earlier) = self.columns.split_last().expect("a network has a column");
        last.layers().chain(earlier.iter().flat_map(|c| c.layers()))
    }

    /// The variables that train, for an optimiser: the last column's and its laterals' (in the order of
    /// [`PolicyNet::named_parameters`], whose first they are).
    pub fn vars(&self) -> Vec<Var> {
        self.current().layers().flat_map(|l| l.vars()).cloned().collect()
    }

    /// Names and shapes of the parameters: CNN `conv1..3`, `fc`, `actor`, `critic`; MLP `actor_fc1..`,
    /// `critic_fc1..`, `actor`, `critic`; each `.weight` then `.bias` (see [`PolicyNet::progressive`] for
    /// the laterals and earlier columns).
    pub fn parameter_shapes(&self) -> Vec<(String, Vec<usize>)> {
        self.layers().flat_map(|l| l.shapes()).collect()
    }

    pub fn parameter_count(&self) -> usize {
        self.parameter_shapes().iter().map(|(_, s)| s.iter().product::<usize>()).sum()
    }

    pub fn named_parameters(&self) -> Result<Vec<NamedParam>> {
        let mut out = Vec::new();
        for l in self.layers() {
            for ((name, shape), var) in l.shapes().into_iter().zip(l.vars()) {
                out.push(NamedParam { name, shape, data: var.as_tensor().flatten_all()?.to_vec1()? });
            }
        }
        Ok(out)
    }

    /// Every variable, in the order of [`PolicyNet::named_parameters`].
    pub(crate) fn all_vars(&self) -> Vec<&Var> {
        self.layers().flat_map(|l| l.vars()).collect()
    }

    /// Loads every parameter of this network from `params` (all names required with their shapes; checked
    /// before anything changes).
    pub fn load_named_parameters(&self, params: &[NamedParam]) -> std::result::Result<(), String> {
        let targets = self.parameter_shapes().into_iter().zip(self.all_vars()).map(|((name, shape), var)| (name, shape, var)).collect();
        load_params(targets, params)
    }

    /// Copies every parameter of `other` (same shapes).
    pub fn copy_from(&self, other: &PolicyNet) -> Result<()> {
        assert_eq!(self.parameter_shapes(), other.parameter_shapes(), "copy_from: different networks");
        for (d, s) in self.all_vars().iter().zip(other.all_vars()) {
            d.set(&s.as_tensor().copy()?)?;
        }
        Ok(())
    }

    pub(super) fn check_obs(&self, obs: ObsRef<'_>, n: usize) -> Result<()> {
        let len = n * self.obs_len();
        match (obs, &self.network) {
            (ObsRef::U8(x), PpoNetwork::NatureCnn) if x.len() == len => Ok(()),
            (ObsRef::F32(x), PpoNetwork::Mlp { .. }) if x.len() == len => Ok(()),
            (ObsRef::U8(x), PpoNetwork::NatureCnn) => {
                bail!("PPO network: {} observation bytes for {n} observations of {:?}", x.len(), self.obs_shape)
            }
            (ObsRef::F32(x), PpoNetwork::Mlp { .. }) => {
                bail!("PPO network: {} observation values for {n} observations of {:?}", x.len(), self.obs_shape)
            }
            (ObsRef::U8(_), _) => bail!("PPO network: u8 observations need the Nature CNN"),
            (ObsRef::F32(_), _) => bail!("PPO network: f32 observations need the MLP"),
        }
    }

    /// `(logits (n, A), values (n,))` of `n` observations; differentiable in the parameters. `scratch`
    /// holds the first layer's patches (CNN). The columns run in order, each reading the earlier ones'
    /// activations through its laterals; only the last one's heads are computed.
    pub(super) fn forward_with(&self, obs: ObsRef<'_>, n: usize, scratch: &mut Vec<f32>) -> Result<(Tensor, Tensor)> {
        self.check_obs(obs, n)?;
        let dev = self.current().actor.w.device();
        let input = match obs {
            ObsRef::U8(x) => {
                let [c, h, w] = self.obs_shape[..] else { unreachable!() };
                let (_, k1, s1) = NATURE_CONVS[0];
                let sizes = nature_sizes(h, w).expect("checked at construction");
                let rows = n * sizes[0].0 * sizes[0].1;
                scratch.resize(rows * c * k1 * k1, 0.0);
                im2col_chw_u8(x, n, c, h, w, k1, s1, scratch);
                Tensor::from_slice(scratch.as_slice(), (rows, c * k1 * k1), dev)?
            }
            ObsRef::F32(x) => Tensor::from_slice(x, (n, self.obs_len()), dev)?,
        };
        if self.composition == Composition::CompoNet {
            return self.componet_forward(&input, n);
        }
        let mut earlier: Vec<ColumnActs> = Vec::with_capacity(self.columns.len() - 1);
        for col in &self.columns[..self.columns.len() - 1] {
            earlier.push(self.column_forward(col, &input, n, &earlier)?.detach());
        }
        let last = self.column_forward(self.current(), &input, n, &earlier)?;
        let head = |layer: &Layer, features: &Tensor, pick: fn(&HeadLaterals) -> &Layer, read: fn(&ColumnActs) -> &Tensor| -> Result<Tensor> {
            let mut z = layer.linear(features)?;
            for (lat, acts) in self.current().laterals.iter().zip(&earlier) {
                if let Some(h) = &lat.heads {
                    z = (z + read(acts).matmul(&pick(h).w.as_tensor().t()?)?)?;
                }
            }
            Ok(z)
        };
        let logits = head(&self.current().actor, &last.features, |l| &l.actor, |a| &a.features)?;
        let values = head(&self.current().critic, &last.critic_features, |l| &l.critic, |a| &a.critic_features)?;
        Ok((logits, values.squeeze(1)?))
    }

    /// A CompoNet's `(logits, values)`: the modules in order, each held one's probabilities stacked for
    /// the later ones (cut from the graph), the last module's logits and its critic's values.
    fn componet_forward(&self, input: &Tensor, n: usize) -> Result<(Tensor, Tensor)> {
        let mut phi: Option<Tensor> = None;
        let (last, earlier) = self.columns.split_last().expect("a network has a column");
        let logits = |col: &Column, acts: &ColumnActs, phi: Option<&Tensor>| {
            col.module.as_ref().expect("a CompoNet column is a module").output(&|x| col.actor.linear(x), &acts.features, phi)
        };
        for col in earlier {
            let acts = self.column_forward(col, input, n, &[])?;
            let probs = candle_nn::ops::softmax(&logits(col, &acts, phi.as_ref())?, D::Minus1)?;
            phi = Some(stack(phi, &probs)?);
        }
        let acts = self.column_forward(last, input, n, &[])?;
        let values = last.critic.linear(&acts.critic_features)?.squeeze(1)?;
        Ok((logits(last, &acts, phi.as_ref())?, values))
    }

    /// One column's trunks on `input` (the first layer's patches, or the observation vectors), with the
    /// laterals from the `earlier` columns' activations.
    fn column_forward(&self, col: &Column, input: &Tensor, n: usize, earlier: &[ColumnActs]) -> Result<ColumnActs> {
        // z + the laterals into trunk layer i (i >= 1) from every earlier column's input of that layer.
        let lateral = |mut z: Tensor, i: usize, critic: bool, hwc: bool| -> Result<Tensor> {
            for (lat, acts) in col.laterals.iter().zip(earlier) {
                let (u, x) = if critic { (&lat.critic_trunk[i - 1], &acts.critic_in[i - 1]) } else { (&lat.trunk[i - 1], &acts.trunk_in[i - 1]) };
                let w = if hwc { u.w2_hwc()? } else { u.w.as_tensor().clone() };
                z = (z + x.matmul(&w.t()?)?)?;
            }
            Ok(z)
        };
        match self.network {
            PpoNetwork::NatureCnn => {
                let [_, h, w] = self.obs_shape[..] else { unreachable!() };
                let sizes = nature_sizes(h, w).expect("checked at construction");
                let l1 = &col.trunk[0];
                let mut a = l1.add_bias(l1.w2()?.apply_op1(ConstPatchesMatmul { patches: input.clone() })?)?.relu()?;
                let mut trunk_in = Vec::with_capacity(3);
                for (i, l) in col.trunk[1..3].iter().enumerate() {
                    let (f_prev, _, _) = NATURE_CONVS[i];
                    let (hh, ww) = sizes[i];
                    let (_, k, s) = NATURE_CONVS[i + 1];
                    let p = a.reshape((n, hh, ww, f_prev))?.apply_op1(Im2ColNhwc { k, s })?;
                    let z = l.add_bias(p.matmul(&l.w2_hwc()?.t()?)?)?;
                    a = lateral(z, i + 1, false, true)?.relu()?;
                    trunk_in.push(p);
                }
                // (n * P, F) NHWC -> (n, F * P) in PyTorch's NCHW flatten order.
                let (f3, p3) = (NATURE_CONVS[2].0, sizes[2].0 * sizes[2].1);
                let flat = a.reshape((n, p3, f3))?.transpose(1, 2)?.contiguous()?.reshape((n, f3 * p3))?;
                let hid = lateral(col.trunk[3].linear(&flat)?, 3, false, false)?.relu()?;
                trunk_in.push(flat);
                Ok(ColumnActs { trunk_in, critic_in: Vec::new(), features: hid.clone(), critic_features: hid })
            }
            PpoNetwork::Mlp { .. } => {
                let run = |layers: &[Layer], critic: bool| -> Result<(Vec<Tensor>, Tensor)> {
                    let mut a = input.clone();
                    let mut ins = Vec::new();
                    for (i, l) in layers.iter().enumerate() {
                        let z = l.linear(&a)?;
                        let z = if i == 0 { z } else { lateral(z, i, critic, false)? };
                        if i > 0 {
                            ins.push(a);
                        }
                        a = z.tanh()?;
                    }
                    Ok((ins, a))
                };
                let (trunk_in, features) = run(&col.trunk, false)?;
                let (critic_in, critic_features) = run(&col.critic_trunk, true)?;
                Ok(ColumnActs { trunk_in, critic_in, features, critic_features })
            }
        }
    }

    /// `(logits (n, A), values (n,))` of `n` observations (differentiable in the parameters).
    pub fn forward(&self, obs: ObsRef<'_>, n: usize) -> Result<(Tensor, Tensor)> {
        self.forward_with(obs, n, &mut Vec::new())
    }

    /// The same as [`PolicyNet::forward`] through candle's `conv2d` on the NCHW float tensor (CNN of one
    /// column; the MLP path is the same): the reference the patch path is tested against.
    pub fn forward_reference(&self, obs: ObsRef<'_>, n: usize) -> Result<(Tensor, Tensor)> {
        let ObsRef::U8(x) = obs else { return self.forward(obs, n) };
        if !self.is_plain() {
            bail!("PPO network: the conv2d reference is of the plain network");
        }
        self.check_obs(obs, n)?;
        let col = self.current();
        let dev = col.actor.w.device();
        let [c, h, w] = self.obs_shape[..] else { unreachable!() };
        let mut a = (Tensor::from_slice(x, (n, c, h, w), dev)?.to_dtype(DType::F32)? / 255.0)?;
        for (l, &(f, _, s)) in col.trunk[..3].iter().zip(&NATURE_CONVS) {
            let b = l.b.as_ref().expect("a trunk layer has a bias");
            a = a.conv2d(l.w.as_tensor(), 0, s, 1, 1)?.broadcast_add(&b.as_tensor().reshape((1, f, 1, 1))?)?.relu()?;
        }
        let hid = col.trunk[3].linear(&a.flatten_from(1)?)?.relu()?;
        Ok((col.actor.linear(&hid)?, col.critic.linear(&hid)?.squeeze(1)?))
    }
}
