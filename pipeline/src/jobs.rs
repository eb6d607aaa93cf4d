//! The batch stages as whole-run jobs (`fame curate`, `fame integrate`): every completed task of a run, in
//! order, into the run itself or into a variant (`variants/<name>/`). A variant reads the run's steps,
//! fast checkpoints and (unless it curated its own) meta buffers, and writes only under its directory.
//! Each job holds the write lock of what it writes and is atomic as a whole (DESIGN.md, "Data safety").

use std::path::{Path, PathBuf};

use fame_storage::atomic;
use fame_storage::manifest::Status;
use fame_storage::{Learner, Manifest, RunDir, Table};

use crate::stages::checkpoints::require_policy;
use crate::config::{MetaActions, RunConfig};
use crate::stages::evaluate::{evaluate_checkpoints, Evaluated};
use crate::stages::curate::{curate_task, CapacityPolicy, CurateOptions, CurateReport};
use crate::io::write_json;
use crate::stages::integrate::integrate_task;
use crate::target::Target;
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

/// What `fame curate` did.
#[derive(Clone, Debug)]
pub struct CurateSummary {
    pub target: PathBuf,
    pub reports: Vec<CurateReport>,
    /// The variant held meta learners trained on its earlier buffers; they are gone with them.
    pub dropped_meta: bool,
}

/// `variants/NAME/curate.json`: the options a variant's own meta buffers were curated with, written inside
/// the variant when its curation is complete.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct CurateRecord {
    pub options: CurateOptions,
    pub after_tasks: u16,
}

/// `variants/NAME/variant.json`: the integration that made a variant's meta learners, written inside the
/// variant when it is complete.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct VariantRecord {
    pub source: PathBuf,
    pub divergence: String,
    pub actions: MetaActions,
    pub epochs: usize,
    pub tasks: u16,
    pub created: String,
}

/// `fame curate`: the meta buffer after every completed task, into the run (when it has none) or into a
/// variant. Atomic as a whole: the buffers are built in a hidden staging directory and put in place in one
/// step, so a killed curation leaves the old state (no buffers, or the variant as it was).
pub fn curate(run: &RunDir, variant: Option<&str>, last_n: Option<u64>, capacity: Option<u64>, policy: Option<&str>) -> Result<CurateSummary> {
    let (_, cfg, done) = completed(run)?;
    let m = &cfg.meta;
    let opts = CurateOptions {
        last_n: last_n.unwrap_or(m.last_n),
        capacity: capacity.unwrap_or(m.capacity),
        policy: policy.map(CapacityPolicy::parse).transpose()?.unwrap_or(m.capacity_policy),
    };
    if opts.last_n == 0 || opts.capacity == 0 {
        return Err(PipelineError::Config(format!(
            "--last-n {} --capacity {}: both must be > 0 (an empty meta buffer trains nothing)",
            opts.last_n, opts.capacity
        )));
    }
    let target = Target::lock(run, variant)?;
    let out = &target.dir;
    if target.is_variant(run) {
        let staged = RunDir::new(atomic::fresh_staging(out.root())?);
        let reports = (0..done).map(|k| curate_task(run, &staged, k, &opts)).collect::<Result<Vec<_>>>()?;
        write_json(&staged.curate_record(), &CurateRecord { options: opts, after_tasks: done })?;
        let dropped_meta = out.checkpoints_dir().join("meta").exists();
        atomic::replace_dir(staged.root(), out.root())?;
        return Ok(CurateSummary { target: out.root().to_path_buf(), reports, dropped_meta });
    }
    let dest = run.table_dir(Table::MetaBuffer);
    if dest.exists() {
        return Err(PipelineError::Config(format!(
            "{} already has meta buffers: pass --variant NAME to write new ones under variants/NAME without touching the run's",
            run.root().display()
        )));
    }
    let staged = RunDir::new(atomic::fresh_staging(&run.root().join("curate"))?);
    let reports = (0..done).map(|k| curate_task(run, &staged, k, &opts)).collect::<Result<Vec<_>>>()?;
    // One rename puts the whole table in place.
    atomic::commit(&staged.table_dir(Table::MetaBuffer), &dest)?;
    remove_dir(staged.root())?;
    Ok(CurateSummary { target: run.root().to_path_buf(), reports, dropped_meta: false })
}

fn remove_dir(dir: &Path) -> Result<()> {
    std::fs::remove_dir_all(dir).map_err(|source| PipelineError::Io { path: dir.to_path_buf(), source })
}

/// The artifact of the manifest that records an integration into the run itself (not a variant).
const INTEGRATION_ARTIFACT: &str = "integration";

/// `fame integrate`: the chain of meta learners over every completed task, then their evaluation on every
/// task. Returns a text summary. Atomic as a whole: the meta learners, their records and evaluations are
/// built in a hidden staging directory; a variant is then replaced whole in one step, and a run receives
/// them by renames that its manifest lists first, so a killed job leaves the old state or, in the instant of
/// the renames, a state the next `fame integrate` repairs by removing exactly the files listed.
pub fn integrate(run: &RunDir, variant: Option<&str>, divergence: &str, actions: Option<&str>, epochs: Option<usize>) -> Result<String> {
    let (mut manifest, cfg, done) = completed(run)?;
    let mut meta = cfg.meta.clone();
    meta.divergence = crate::config::DivergenceName::parse(divergence)?;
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
    let target = Target::lock(run, variant)?;
    let out = &target.dir;
    let staged = if target.is_variant(run) {
        if out.table_dir(Table::MetaBuffer).exists() && !out.curate_record().exists() {
            return Err(PipelineError::Invalid(format!(
                "{}: its meta buffers have no curate.json, so their curation never finished (an earlier fame was \
                 stopped during `fame curate`); run `fame curate {} --variant {}` again first",
                out.root().display(),
                run.root().display(),
                variant.unwrap_or_default()
            )));
        }
        let staged = RunDir::new(atomic::fresh_staging(out.root())?);
        // The variant's own buffers (and their record) carry over into its new state.
        if out.curate_record().exists() {
            link_tree(&out.table_dir(Table::MetaBuffer), &staged.table_dir(Table::MetaBuffer))?;
            link_tree(&out.curate_record(), &staged.curate_record())?;
        }
        staged
    } else {
        repair_integration(run, &mut manifest)?;
        let has_meta = fame_storage::Checkpoints::new(run).get(Learner::Meta, 0)?.is_some();
        if has_meta {
            return Err(PipelineError::Config(format!(
                "{} already has meta learners: pass --variant NAME to write new ones under variants/NAME without touching the run's",
                run.root().display()
            )));
        }
        RunDir::new(atomic::fresh_staging(&run.root().join("integrate"))?)
    };
    let replaced = target.is_variant(run) && out.checkpoints_dir().join("meta").exists();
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
        let r = integrate_task(run, &staged, &manifest, k, &meta)?;
        let policy = require_policy(&staged, Learner::Meta, k)?;
        evaluate_checkpoints(&staged, &manifest, &spaces, k, &[Evaluated::new(Learner::Meta, policy)], &cfg.eval, cfg.seed)?;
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
    if target.is_variant(run) {
        let record = VariantRecord {
            source: run.root().to_path_buf(),
            divergence: divergence.into(),
            actions: meta.actions,
            epochs: meta.epochs,
            tasks: done,
            created: fame_storage::manifest::now(),
        };
        write_json(&staged.variant_record(), &record)?;
        atomic::replace_dir(staged.root(), out.root())?;
    } else {
        move_into_run(run, &mut manifest, &staged)?;
    }
    let means = crate::metrics::eval_scores(out, crate::metrics::Score::Return)?;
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

/// Moves a staged integration into the run: the meta checkpoints, the integration records and the
/// evaluation parts, each to a name that does not exist yet. The manifest lists them (`running`) before the
/// first rename and is marked `complete` after the last.
fn move_into_run(run: &RunDir, manifest: &mut Manifest, staged: &RunDir) -> Result<()> {
    let mut moves: Vec<(PathBuf, PathBuf)> = Vec::new();
    for c in fame_storage::Checkpoints::new(staged).list()? {
        let name = c.dir.file_name().expect("task=NN").to_owned();
        moves.push((c.dir.clone(), run.checkpoints_dir().join(Learner::Meta.as_str()).join(name)));
    }
    let records = fame_storage::layout::INTEGRATION_DIR;
    for entry in std::fs::read_dir(staged.root().join(records)).into_iter().flatten().flatten() {
        // The staging directory's ledger and temporaries stay behind: each record is recorded where it lands.
        let name = entry.file_name().to_string_lossy().into_owned();
        if name == fame_storage::digest::LEDGER || fame_storage::layout::is_temporary(&name) {
            continue;
        }
        moves.push((entry.path(), run.root().join(records).join(entry.file_name())));
    }
    let mut next = fame_storage::parts(run, Table::Evals)?.iter().map(|p| p.number + 1).max().unwrap_or(0);
    for part in fame_storage::parts(staged, Table::Evals)? {
        moves.push((part.path.clone(), run.table_dir(Table::Evals).join(fame_storage::layout::part_file_name(next))));
        next += 1;
    }
    let relative = |p: &Path| p.strip_prefix(run.root()).expect("inside the run").to_string_lossy().into_owned();
    if let Some((_, to)) = moves.iter().find(|(_, to)| to.exists()) {
        return Err(PipelineError::Invalid(format!("{} exists already: the run changed while it was integrated", to.display())));
    }
    let files: Vec<String> = moves.iter().map(|(_, to)| relative(to)).collect();
    manifest.set_artifact_files(INTEGRATION_ARTIFACT, Status::Running, files.clone());
    manifest.save(run)?;
    for (from, to) in &moves {
        let parent = to.parent().expect("inside the run");
        std::fs::create_dir_all(parent).map_err(|source| PipelineError::Io { path: parent.to_path_buf(), source })?;
        atomic::commit(from, to)?;
    }
    manifest.set_artifact_files(INTEGRATION_ARTIFACT, Status::Complete, files);
    manifest.save(run)?;
    remove_dir(staged.root())
}

/// Repairs a run whose integration (by `fame integrate RUN`) was killed while its files were moved in:
/// removes exactly the files its manifest lists, so the run is back to its state before the job.
fn repair_integration(run: &RunDir, manifest: &mut Manifest) -> Result<()> {
    let Some(a) = manifest.artifacts.get(INTEGRATION_ARTIFACT) else { return Ok(()) };
    if a.status == Status::Complete {
        return Ok(());
    }
    for rel in a.files.clone() {
        let path = run.root().join(&rel);
        if rel.split('/').any(|c| c == ".." || c.is_empty()) || Path::new(&rel).is_absolute() {
            return Err(PipelineError::Invalid(format!("{}: artifact `{INTEGRATION_ARTIFACT}` names `{rel}`, not a path inside the run", run.manifest_path().display())));
        }
        match std::fs::symlink_metadata(&path) {
            Ok(m) if m.is_dir() => remove_dir(&path)?,
            Ok(_) => fame_storage::digest::remove_file(&path)?,
            Err(_) => {}
        }
    }
    manifest.artifacts.remove(INTEGRATION_ARTIFACT);
    manifest.save(run)?;
    Ok(())
}

/// Hard-links the files of `from` (a file, or a directory tree) at `to`, copying where links are refused.
fn link_tree(from: &Path, to: &Path) -> Result<()> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| PipelineError::Io { path, source }
    };
    if from.is_file() {
        if let Some(parent) = to.parent() {
            std::fs::create_dir_all(parent).map_err(io(parent))?;
        }
        if std::fs::hard_link(from, to).is_err() {
            std::fs::copy(from, to).map_err(io(to))?;
        }
        return Ok(());
    }
    std::fs::create_dir_all(to).map_err(io(to))?;
    for entry in std::fs::read_dir(from).map_err(io(from))? {
        let entry = entry.map_err(io(from))?;
        link_tree(&entry.path(), &to.join(entry.file_name()))?;
    }
    Ok(())
}
