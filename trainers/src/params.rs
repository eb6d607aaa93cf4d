//! A network's parameters as plain data (a name, a shape, the values: what checkpoints store), and the one
//! loader that sets a network's variables from them, all or nothing.

use candle_core::{Tensor, Var};

/// One parameter as plain data, for checkpoints: a name, a shape (C order) and the values.
#[derive(Clone, Debug, PartialEq)]
pub struct NamedParam {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// Sets every variable of `targets` (its parameter's name, shape, variable) from the parameter of that name
/// in `params` (other names ignored). All are checked first, so a failed load changes nothing; the error
/// names the first parameter missing or misshapen.
pub(crate) fn load_params(targets: Vec<(String, Vec<usize>, &Var)>, params: &[NamedParam]) -> std::result::Result<(), String> {
    let mut found = Vec::with_capacity(targets.len());
    for (name, shape, _) in &targets {
        let p = params.iter().find(|p| &p.name == name).ok_or_else(|| format!("parameter `{name}` missing"))?;
        if &p.shape != shape || p.data.len() != shape.iter().product::<usize>() {
            return Err(format!("parameter `{name}`: shape {:?} with {} values, the network needs {shape:?}", p.shape, p.data.len()));
        }
        found.push(p);
    }
    for (p, (_, _, var)) in found.into_iter().zip(targets) {
        let t = Tensor::from_slice(&p.data, p.shape.as_slice(), var.device()).map_err(|e| e.to_string())?;
        var.set(&t).map_err(|e| e.to_string())?;
    }
    Ok(())
}
