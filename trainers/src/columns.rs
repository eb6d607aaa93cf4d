//! Networks of a column per task, ProgressiveNet's and CompoNet's, over PPO and SAC: how the columns
//! compose ([`Composition`], as a checkpoint card records it), and the names of their parameters: column
//! `k` of an earlier task under `col{k}.`, the last one under the plain network's names, so that a task's
//! network grows by renaming ([`grow_columns_in`]) and an earlier task's is a view ([`column_view_in`]).

use serde::{Deserialize, Serialize};

use crate::params::NamedParam;

/// How a PPO network of several task columns composes them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Composition {
    /// ProgressiveNet's lateral adapters (Rusu et al. 2016; [`crate::ppo::PolicyNet::progressive`]) into
    /// every layer but the first, a PPO network's actor and critic heads included (fame before definitions
    /// 3; a card that names no composition). One column is the plain network.
    #[default]
    Progressive,
    /// ProgressiveNet's lateral adapters into the trunk alone: PPO's conv2, conv3 and fc (the MLP's hidden
    /// layers), each task's heads reading its own column's features, as the authors' Atari
    /// `progressive_net.py` (CompoNet's code). A SAC actor's laterals are its `fc2`'s under either name.
    #[serde(rename = "progressive-trunk")]
    ProgressiveTrunk,
    /// CompoNet's modules ([`crate::componet`]).
    CompoNet,
}

impl Composition {
    /// The composition a card leaves unnamed ([`Composition::Progressive`]).
    pub fn is_progressive(&self) -> bool {
        *self == Composition::Progressive
    }

    /// Whether the columns compose through lateral adapters (either of ProgressiveNet's).
    pub fn has_laterals(&self) -> bool {
        matches!(self, Composition::Progressive | Composition::ProgressiveTrunk)
    }

    /// Whether a PPO network's actor and critic heads take laterals from the earlier columns' features.
    pub fn head_laterals(&self) -> bool {
        *self == Composition::Progressive
    }
}

/// The name prefix of column `k` of a network of `columns` columns (the last one's names are plain).
pub fn column_prefix(k: usize, columns: usize) -> String {
    if k + 1 == columns {
        String::new()
    } else {
        format!("col{k}.")
    }
}

/// The earlier column a parameter of a progressive network is of (`col{k}.*`); `None`: the last column's
/// (plain names and `lateral{j}.*`).
fn earlier_column(name: &str) -> Option<usize> {
    name.strip_prefix("col")?.split_once('.')?.0.parse().ok()
}

/// The parameters of a network of `stored_columns + 1` columns that goes on from a stored one of
/// `stored_columns` (ProgressiveNet's and CompoNet's next task): the stored network's columns, its last one
/// now named as column `stored_columns - 1` (held from now on), and the last column of `fresh` (a fresh
/// network of the new size) with its adapters from all of them.
pub fn grow_columns(stored: &[NamedParam], fresh: &[NamedParam], stored_columns: usize) -> Vec<NamedParam> {
    grow_columns_in("", stored, fresh, stored_columns)
}

/// [`grow_columns`] for columns whose names are under `scope` (`""` for a PPO network, `actor.` for a SAC
/// agent's CompoNet actor); the names outside it (a SAC agent's critics and temperature) are the new
/// task's, from `fresh`.
pub fn grow_columns_in(scope: &str, stored: &[NamedParam], fresh: &[NamedParam], stored_columns: usize) -> Vec<NamedParam> {
    let prefix = column_prefix(stored_columns - 1, stored_columns + 1);
    let held = stored.iter().filter_map(|p| {
        let rest = p.name.strip_prefix(scope)?;
        Some(match earlier_column(rest) {
            None => NamedParam { name: format!("{scope}{prefix}{rest}"), ..p.clone() },
            Some(_) => p.clone(),
        })
    });
    let new = fresh.iter().filter(|p| p.name.strip_prefix(scope).is_none_or(|rest| earlier_column(rest).is_none()));
    held.chain(new.cloned()).collect()
}

/// The parameters of the network made of columns `0..=p` of a progressive network of `columns` columns
/// (the network of the task that column `p` learnt): column `p`'s under the plain names.
pub fn column_view(params: &[NamedParam], columns: usize, p: usize) -> Vec<NamedParam> {
    column_view_in("", params, columns, p)
}

/// [`column_view`] for columns whose names are under `scope` (as [`grow_columns_in`]); the names outside it
/// are kept.
pub fn column_view_in(scope: &str, params: &[NamedParam], columns: usize, p: usize) -> Vec<NamedParam> {
    let own = column_prefix(p, columns);
    params
        .iter()
        .filter_map(|q| {
            let Some(rest) = q.name.strip_prefix(scope) else { return Some(q.clone()) };
            match earlier_column(rest).unwrap_or(columns - 1).cmp(&p) {
                std::cmp::Ordering::Less => Some(q.clone()),
                std::cmp::Ordering::Equal => Some(NamedParam { name: format!("{scope}{}", &rest[own.len()..]), ..q.clone() }),
                std::cmp::Ordering::Greater => None,
            }
        })
        .collect()
}
