//! `fame curate`: builds the meta buffer after each task from the stored steps, with no environment and no
//! network. The buffer after task k holds the last N training steps of task k (a polars query over the
//! Parquet store finds them) and what the buffer after task k-1 kept, cut to the capacity by a policy:
//! `balanced` keeps an equal share of the most recent samples of every task (the paper's objective
//! weighs tasks equally), `fifo` drops the oldest samples first.

use std::collections::BTreeMap;

use fame_storage::{Action, BatchRows, MetaRow, Phase, RunDir, StepRow, Table, TableWriter, WriterOptions};
use polars::prelude::*;
use serde::{Deserialize, Serialize};

use crate::stages::policy::{ActionBatch, ObsBuf};
use crate::io::for_each_batch;
use crate::{PipelineError, Result};

/// What a curation keeps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurateOptions {
    pub last_n: u64,
    pub capacity: u64,
    pub policy: CapacityPolicy,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CapacityPolicy {
    Balanced,
    Fifo,
}

impl CapacityPolicy {
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "balanced" => Ok(CapacityPolicy::Balanced),
            "fifo" => Ok(CapacityPolicy::Fifo),
            other => Err(PipelineError::Config(format!("capacity policy `{other}`: use balanced or fifo"))),
        }
    }
}

/// What the meta buffer after one task holds.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CurateReport {
    pub after_task: u16,
    /// Samples per source task position.
    pub per_task: BTreeMap<u16, u64>,
    pub total: u64,
}

/// The first and last step index of task `position`'s training phase (a polars query over `steps`).
fn train_range(run: &RunDir, position: u16) -> Result<Option<(u64, u64)>> {
    let dir = run.table_dir(Table::Steps);
    let polars_err = |source: PolarsError| PipelineError::Storage(fame_storage::StorageError::Polars { path: dir.clone(), source });
    let query = fame_storage::scan(run, Table::Steps)?
        .filter(col("task").cast(DataType::Int64).eq(lit(position as i64)).and(col("phase").cast(DataType::String).eq(lit(Phase::Train.as_str()))))
        .select([col("index").min().alias("first"), col("index").max().alias("last"), col("index").count().alias("n")]);
    let df = fame_storage::reader::collect(run, Table::Steps, query)?;
    let get = |name: &str| -> Result<Option<u64>> {
        let s = df.column(name).map_err(polars_err)?.cast(&DataType::UInt64).map_err(polars_err)?;
        Ok(s.u64().map_err(polars_err)?.get(0))
    };
    let n = get("n")?.unwrap_or(0);
    Ok(match (get("first")?, get("last")?) {
        (Some(first), Some(last)) if n > 0 => Some((first, last)),
        _ => None,
    })
}

/// Builds `meta_buffer/after_task=k` in `target` (the run itself or a variant) from the steps of `source`
/// and the buffer after task k-1 in `target`. Replaces an existing partition only once the new one is
/// written.
pub fn curate_task(source: &RunDir, target: &RunDir, k: u16, opts: &CurateOptions) -> Result<CurateReport> {
    let (first, last) = train_range(source, k)?
        .ok_or_else(|| PipelineError::Invalid(format!("{}: task {k} has no training steps to curate", source.root().display())))?;
    let from = first.max((last + 1).saturating_sub(opts.last_n));
    let spaces = fame_storage::reader::table_spaces(source, Table::Steps)?.expect("steps exist");

    // Source indices of every sample kept so far, per source task, in order.
    let mut indices: BTreeMap<u16, Vec<u64>> = BTreeMap::new();
    if k > 0 {
        for_each_batch(target, Table::MetaBuffer, Some(k - 1), |rows: &BatchRows<'_>| {
            for r in rows.iter::<MetaRow>() {
                let r = r?;
                indices.entry(r.source_task_position).or_default().push(r.source_index);
            }
            Ok(())
        })?;
    }
    indices.insert(k, (from..=last).collect());
    let keep_from = keep_thresholds(&indices, opts);

    let tmp = target.table_dir(Table::MetaBuffer).join(format!(".after_task={k:02}.tmp"));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|source| PipelineError::Io { path: tmp.clone(), source })?;
    }
    let mut writer = TableWriter::create(&tmp, Table::MetaBuffer, &spaces, WriterOptions::default())?;
    let mut per_task: BTreeMap<u16, u64> = BTreeMap::new();
    if k > 0 {
        for_each_batch(target, Table::MetaBuffer, Some(k - 1), |rows: &BatchRows<'_>| {
            for r in rows.iter::<MetaRow>() {
                let r = r?;
                if r.source_index >= keep_from[&r.source_task_position] {
                    *per_task.entry(r.source_task_position).or_default() += 1;
                    writer.push(&MetaRow { after_task: k, ..r }).map_err(|e| e.to_string())?;
                }
            }
            Ok(())
        })?;
    }
    for_each_batch(source, Table::Steps, Some(k), |rows: &BatchRows<'_>| {
        for r in rows.iter::<StepRow>() {
            let r = r?;
            if r.phase == Phase::Train && r.index >= from.max(keep_from[&k]) && r.index <= last {
                *per_task.entry(k).or_default() += 1;
                writer.push(&MetaRow {
                    after_task: k,
                    source_task_position: k,
                    source_task_index: r.task_index,
                    source_index: r.index,
                    observation: r.observation,
                    action: r.action,
                })
                .map_err(|e| e.to_string())?;
            }
        }
        Ok(())
    })?;
    writer.finish()?;
    let dir = target.partition_dir(Table::MetaBuffer, k);
    if dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(|source| PipelineError::Io { path: dir.clone(), source })?;
    }
    std::fs::rename(&tmp, &dir).map_err(|source| PipelineError::Io { path: dir.clone(), source })?;
    let total = per_task.values().sum();
    Ok(CurateReport { after_task: k, per_task, total })
}

/// For each source task, the smallest source index kept under the capacity policy.
fn keep_thresholds(indices: &BTreeMap<u16, Vec<u64>>, opts: &CurateOptions) -> BTreeMap<u16, u64> {
    let total: u64 = indices.values().map(|v| v.len() as u64).sum();
    let mut out: BTreeMap<u16, u64> = indices.iter().map(|(&t, v)| (t, v.first().copied().unwrap_or(0))).collect();
    if total <= opts.capacity {
        return out;
    }
    match opts.policy {
        CapacityPolicy::Balanced => {
            // Water-filling: tasks under the equal share keep everything, the rest share what is left.
            let mut sizes: Vec<(u16, u64)> = indices.iter().map(|(&t, v)| (t, v.len() as u64)).collect();
            sizes.sort_by_key(|&(_, n)| n);
            let mut left = opts.capacity;
            for (i, &(t, n)) in sizes.iter().enumerate() {
                let share = left / (sizes.len() - i) as u64;
                let keep = n.min(share);
                left -= keep;
                let v = &indices[&t];
                out.insert(t, if keep == 0 { u64::MAX } else { v[v.len() - keep as usize] });
            }
        }
        CapacityPolicy::Fifo => {
            let mut all: Vec<u64> = indices.values().flatten().copied().collect();
            all.sort_unstable();
            let cut = all[(total - opts.capacity) as usize];
            for v in out.values_mut() {
                *v = (*v).max(cut);
            }
        }
    }
    out
}

/// The meta buffer after task k as plain data: observations (`obs_len` values each), actions and source
/// task positions.
pub struct MetaBuffer {
    pub obs: ObsBuf,
    pub actions: ActionBatch,
    pub tasks: Vec<u16>,
    pub obs_len: usize,
}

/// Reads `meta_buffer/after_task=k` of `dir`.
pub fn read_meta_buffer(dir: &RunDir, k: u16) -> Result<MetaBuffer> {
    let mut b: Option<MetaBuffer> = None;
    for_each_batch(dir, Table::MetaBuffer, Some(k), |rows: &BatchRows<'_>| {
        for r in rows.iter::<MetaRow>() {
            let r = r?;
            let (len, dim) = (match r.observation { fame_storage::Value::Bytes(o) => o.len(), fame_storage::Value::Floats(o) => o.len() }, match r.action { Action::Discrete(_) => 0, Action::Continuous(v) => v.len() });
            let b = b.get_or_insert_with(|| MetaBuffer {
                obs: match r.observation {
                    fame_storage::Value::Bytes(_) => ObsBuf::U8(Vec::new()),
                    fame_storage::Value::Floats(_) => ObsBuf::F32(Vec::new()),
                },
                actions: if dim == 0 { ActionBatch::Discrete(Vec::new()) } else { ActionBatch::Continuous { dim, values: Vec::new() } },
                tasks: Vec::new(),
                obs_len: len,
            });
            if len != b.obs_len {
                return Err(format!("observations of {len} and {} values in one meta buffer", b.obs_len));
            }
            match (&mut b.obs, r.observation) {
                (ObsBuf::U8(v), fame_storage::Value::Bytes(o)) => v.extend_from_slice(o),
                (ObsBuf::F32(v), fame_storage::Value::Floats(o)) => v.extend_from_slice(o),
                _ => return Err("byte and float observations in one meta buffer".into()),
            }
            match (&mut b.actions, r.action) {
                (ActionBatch::Discrete(v), Action::Discrete(a)) => v.push(usize::try_from(a).map_err(|_| format!("negative action {a}"))?),
                (ActionBatch::Continuous { dim, values }, Action::Continuous(a)) if a.len() == *dim => values.extend_from_slice(a),
                _ => return Err("actions of different kinds or sizes in one meta buffer".into()),
            }
            b.tasks.push(r.source_task_position);
        }
        Ok(())
    })?;
    b.ok_or_else(|| {
        PipelineError::Invalid(format!(
            "{}: the meta buffer after task {k} is missing or empty (run `fame curate` first)",
            dir.partition_dir(Table::MetaBuffer, k).display()
        ))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn idx(spec: &[(u16, std::ops::Range<u64>)]) -> BTreeMap<u16, Vec<u64>> {
        spec.iter().map(|(t, r)| (*t, r.clone().collect())).collect()
    }

    #[test]
    fn capacity_policies() {
        let i = idx(&[(0, 0..100), (1, 200..210), (2, 300..400)]);
        let under = CurateOptions { last_n: 0, capacity: 1000, policy: CapacityPolicy::Balanced };
        assert_eq!(keep_thresholds(&i, &under), BTreeMap::from([(0, 0), (1, 200), (2, 300)]));
        // 90 slots: task 1 keeps its 10, tasks 0 and 2 share 80: the 40 most recent each.
        let bal = CurateOptions { capacity: 90, ..under.clone() };
        assert_eq!(keep_thresholds(&i, &bal), BTreeMap::from([(0, 60), (1, 200), (2, 360)]));
        // FIFO: drop the 120 oldest: all of task 0 and 1, 10 of task 2.
        let fifo = CurateOptions { capacity: 90, policy: CapacityPolicy::Fifo, ..under };
        let t = keep_thresholds(&i, &fifo);
        assert_eq!(t[&2], 310);
        assert!(t[&0] > 99 && t[&1] > 209);
    }
}
