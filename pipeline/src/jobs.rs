//! The batch stages as whole-run jobs (`fame curate`, `fame integrate`): every completed task of a run, in
//! order, into the run itself or into a variant (`variants/<name>/`). A variant reads the run's steps,
//! fast checkpoints and (unless it curated its own) meta buffers, and writes only under its directory.

use fame_storage::manifest::Status;
use fame_storage::{Learner, Manifest, RunDir, Table};

use crate::checkpoints::require_policy;
use crate::config::{MetaActions, RunConfig};
use crate::continual::{eval_means, evaluate_checkpoints, Evaluated};
use crate::curate::{curate_task, CapacityPolicy, CurateOptions, CurateReport};
use crate::integrate::{integrate_task, write_json};
use crate::{PipelineError, Result};

/// The run's manifest, its resolved config and the number of completed tasks (from the first).
fn completed(run: &RunDir) -> Result<(Manifest, RunConfig, u16)> {
    let manifest = Manifest::load(run)?;
    let cfg = RunConfig::from_manifest(run, &manifest)?;
    let done = manifest.sequence.iter().take_while(|t| t.status == Status::Complete).count() as u16;
    if done == 0 {
        return Err(PipelineError::Invalid(format!("{}: no task of the run is complete", run.root().display())));
    }
    Ok((manifest, cfg, done))
}

/// Where a job writes: the variant, or the run itself when it holds no such artifacts yet.
fn target(run: &RunDir, variant: Option<&str>, what: &str, exists: bool) -> Result<RunDir> {
    match variant {
        Some(name) => {
            if name.is_empty() || name.contains(['/', '\\']) || name.starts_with('.') {
                return Err(PipelineError::Config(format!("variant name `{name}`: use a plain directory name")));
            }
            Ok(run.variant(name))
        }
        None if exists => Err(PipelineError::Config(format!(
            "{} already has {what}: pass --variant NAME to write new ones under variants/NAME without touching the run's",
            run.root().display()
        ))),
        None => Ok(run.clone()),
    }
}

/// `fame curate`: the meta buffer after every completed task.
pub fn curate(run: &RunDir, variant: Option<&str>, last_n: Option<u64>, capacity: Option<u64>, policy: Option<&str>) -> Result<Vec<CurateReport>> {
    let (_, cfg, done) = completed(run)?;
    let out = target(run, variant, "meta buffers", run.table_dir(Table::MetaBuffer).exists())?;
    let m = &cfg.meta;
    let opts = CurateOptions {
        last_n: last_n.unwrap_or(m.last_n),
        capacity: capacity.unwrap_or(m.capacity),
        policy: CapacityPolicy::parse(policy.unwrap_or(&m.capacity_policy))?,
    };
    if opts.last_n == 0 || opts.capacity == 0 {
        return Err(PipelineError::Config(format!(
            "--last-n {} --capacity {}: both must be > 0 (an empty meta buffer trains nothing)",
            opts.last_n, opts.capacity
        )));
    }
    let reports = (0..done).map(|k| curate_task(run, &out, k, &opts)).collect::<Result<Vec<_>>>()?;
    if variant.is_some() {
        write_json(&out.root().join("curate.json"), &serde_json::json!({ "options": opts, "after_tasks": done }))?;
    }
    Ok(reports)
}

/// `fame integrate`: the chain of meta learners over every completed task, then their evaluation on every
/// task. Returns a text summary.
pub fn integrate(run: &RunDir, variant: Option<&str>, divergence: &str, actions: Option<&str>, epochs: Option<usize>) -> Result<String> {
    let (manifest, cfg, done) = completed(run)?;
    let has_meta = fame_storage::Checkpoints::new(run).get(Learner::Meta, 0)?.is_some();
    let out = target(run, variant, "meta learners", has_meta)?;
    let mut meta = cfg.meta.clone();
    meta.divergence = divergence.to_string();
    meta.divergence_for(&cfg.learner.kind()?)?;
    if let Some(a) = actions {
        meta.actions = match a {
            "behaviour" | "behavior" => MetaActions::Behaviour,
            "greedy" => MetaActions::Greedy,
            other => return Err(PipelineError::Config(format!("--actions {other}: use behaviour or greedy"))),
        };
    }
    if let Some(e) = epochs {
        meta.epochs = e;
    }
    meta.check().map_err(|e| match e {
        PipelineError::Config(m) => PipelineError::Config(m.replace("meta.epochs", "--epochs")),
        other => other,
    })?;
    let replaced = out != *run && out.checkpoints_dir().join("meta").exists();
    if out != *run {
        // A variant's meta learners are rebuilt whole: its earlier ones, their integration records and
        // evaluations go (a buffer it curated stays: the integration reads it).
        for d in [out.checkpoints_dir().join("meta"), out.root().join("integration"), out.table_dir(Table::Evals)] {
            if d.exists() {
                std::fs::remove_dir_all(&d).map_err(|source| PipelineError::Io { path: d.clone(), source })?;
            }
        }
    }
    let actions = serde_json::to_value(meta.actions).expect("serialises");
    let mut text = format!(
        "{} -> {}: divergence {divergence}, actions {}, {} epochs{}\n",
        run.root().display(),
        out.root().display(),
        actions.as_str().unwrap_or("?"),
        meta.epochs,
        if replaced { " (the variant's earlier meta learners replaced)" } else { "" }
    );
    let spaces = manifest.spaces.clone();
    for k in 0..done {
        let r = integrate_task(run, &out, &manifest, k, &meta)?;
        let policy = require_policy(&out, Learner::Meta, k)?;
        evaluate_checkpoints(&out, &manifest, &spaces, k, &[Evaluated::new(Learner::Meta, policy)], &cfg.eval, cfg.seed)?;
        text += &format!(
            "after task {k}: {} samples from {} task{}, loss {:.4} -> {:.4} ({:.1} s)\n",
            r.report.samples,
            r.report.tasks,
            if r.report.tasks == 1 { "" } else { "s" },
            r.report.loss_before,
            r.report.loss_after,
            r.report.seconds
        );
    }
    write_json(&out.root().join("variant.json"), &serde_json::json!({
        "source": run.root(), "divergence": divergence, "actions": meta.actions, "epochs": meta.epochs, "tasks": done,
        "created": fame_storage::manifest::now(),
    }))?;
    let means = eval_means(&out)?;
    let last = done - 1;
    text += &format!("meta learner after task {last}, mean evaluation return per task:");
    for t in &manifest.sequence {
        if let Some(v) = means.get(&("meta".to_string(), last, t.position)) {
            text += &format!(" {}={v:.2}", t.position);
        }
    }
    text.push('\n');
    Ok(text)
}
