//! `fame verify PATH`: every file of a run, a variant, a sweep or an export checked as `git fsck` checks a
//! repository. Each file is checked against its directory's ledger (`fame_storage::digest`) and by what it
//! is: a table's Parquet part decoded whole against the table's schema, a checkpoint's weights and card
//! parsed, a model's `fame:checkpoint_sha256` against the weights beside it, a manifest or record parsed.
//! Every bad file is named with what is wrong and how to repair it where the run can (export a model again,
//! run an integration again); files written before fame recorded digests are checked by their structure
//! alone and counted as such. It reads only, and follows no symbolic link.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use fame_storage::digest::{self, Recorded, LEDGER};
use fame_storage::layout::is_temporary;
use fame_storage::{checkpoint, reader, Table};

use crate::stages::export::{exported_from_other_weights, CHECKPOINT_DIGEST_KEY};

/// A file `fame verify` found wrong.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Finding {
    pub path: PathBuf,
    pub problem: String,
    /// The command that makes the file again, or what to do where the run cannot.
    pub repair: String,
}

/// What `fame verify` found.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct VerifyReport {
    /// Files checked, and their bytes.
    pub files: u64,
    pub bytes: u64,
    /// Files whose digest matched their ledger's.
    pub matched: u64,
    /// Files with no digest to check against (written before fame recorded digests, or not by fame): checked
    /// by their structure alone.
    pub unrecorded: Vec<PathBuf>,
    /// Temporary files an unfinished writer left (the next writer of their directory removes them).
    pub leftovers: Vec<PathBuf>,
    pub bad: Vec<Finding>,
}

/// Verifies every file below `root` (a run, a variant, a sweep or an export directory).
pub fn verify(root: &Path) -> crate::Result<VerifyReport> {
    let meta = fs::symlink_metadata(root).map_err(|source| crate::PipelineError::Io { path: root.to_path_buf(), source })?;
    if !meta.is_dir() {
        return Err(crate::PipelineError::Invalid(format!("{}: not a directory (fame verify checks a run, variant, sweep or export)", root.display())));
    }
    let mut report = VerifyReport::default();
    walk(root, root, &mut report);
    Ok(report)
}

fn walk(root: &Path, dir: &Path, report: &mut VerifyReport) {
    let ledger = match digest::ledger(dir) {
        Ok(l) => l,
        Err(e) => {
            report.bad.push(finding(root, &dir.join(LEDGER), e.to_string()));
            None
        }
    };
    let mut entries: Vec<_> = match fs::read_dir(dir) {
        Ok(rd) => rd.flatten().collect(),
        Err(e) => return report.bad.push(finding(root, dir, format!("cannot be listed: {e}"))),
    };
    entries.sort_by_key(|e| e.file_name());
    let mut seen = Vec::new();
    for entry in entries {
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        let Ok(kind) = entry.file_type() else { continue };
        if kind.is_symlink() {
            report.bad.push(Finding {
                path,
                problem: "a symbolic link: fame writes none, and verify does not follow it".into(),
                repair: "replace it with the file or directory it points to".into(),
            });
        } else if kind.is_dir() && name.starts_with('.') {
            // A staging or parked directory of an unfinished writer (`.NAME.new`, `.NAME.old`): its next
            // writer clears it; its files were never in place.
            report.leftovers.push(path);
        } else if kind.is_dir() {
            walk(root, &path, report);
        } else if name == LEDGER || name.ends_with(".lock") {
            continue;
        } else if is_temporary(&name) {
            report.leftovers.push(path);
        } else {
            seen.push(name.clone());
            let recorded = ledger.as_ref().map_or(Recorded::NoLedger, |l| l.get(&name).cloned().map_or(Recorded::Unlisted, Recorded::Digests));
            check_file(root, &path, recorded, report);
        }
    }
    // A file the ledger lists that is gone.
    for name in ledger.iter().flat_map(BTreeMap::keys) {
        if !seen.contains(name) && !is_temporary(name) && name != LEDGER {
            report.bad.push(finding(root, &dir.join(name), "listed in the directory's .fame.sha256 but missing".into()));
        }
    }
}

fn check_file(root: &Path, path: &Path, recorded: Recorded, report: &mut VerifyReport) {
    report.files += 1;
    report.bytes += fs::metadata(path).map_or(0, |m| m.len());
    match recorded {
        Recorded::Digests(d) => match digest::sha256_file(path).and_then(|found| digest::compare(path, &d, &found)) {
            Ok(_) => report.matched += 1,
            // Its structure may be intact, but its bytes are not what fame wrote: one finding is enough.
            Err(e) => return report.bad.push(finding(root, path, e.to_string())),
        },
        Recorded::Unlisted | Recorded::NoLedger => report.unrecorded.push(path.to_path_buf()),
    }
    if let Err(problem) = structure(path) {
        report.bad.push(finding(root, path, problem));
    }
}

/// Checks a file by what its name says it is; Ok for files of no kind fame knows (an export's README).
fn structure(path: &Path) -> Result<(), String> {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let ext = path.extension().map(|e| e.to_string_lossy().into_owned()).unwrap_or_default();
    match ext.as_str() {
        "parquet" => match table_of(path) {
            Some(table) => {
                let part = reader::open_part(path, table, None).map_err(|e| e.to_string())?;
                for batch in part.reader {
                    batch.map_err(|e| e.to_string())?;
                }
                Ok(())
            }
            None => Ok(()),
        },
        "safetensors" => checkpoint::read_weights(path).map(|_| ()).map_err(|e| e.to_string()),
        "json" => {
            let text = fs::read(path).map_err(|e| e.to_string())?;
            let value: serde_json::Value = serde_json::from_slice(&text).map_err(|e| format!("not JSON: {e}"))?;
            if name == checkpoint::CARD {
                serde_json::from_value::<fame_storage::CheckpointCard>(value).map_err(|e| format!("not a checkpoint card: {e}"))?;
            } else if name == fame_storage::layout::MANIFEST {
                serde_json::from_value::<fame_storage::Manifest>(value).map_err(|e| format!("not a manifest: {e}"))?;
            }
            Ok(())
        }
        "onnx" => model(path),
        _ => Ok(()),
    }
}

/// A model's metadata against the weights beside it.
fn model(path: &Path) -> Result<(), String> {
    let bytes = fs::read(path).map_err(|e| e.to_string())?;
    let metadata = fame_onnx::read_metadata(&bytes).map_err(|e| format!("not an ONNX model: {e}"))?;
    let Some((_, exported_from)) = metadata.iter().find(|(k, _)| k == CHECKPOINT_DIGEST_KEY) else { return Ok(()) };
    match exported_from_other_weights(&path.with_file_name(checkpoint::WEIGHTS), exported_from) {
        Ok(None) => Ok(()),
        Ok(Some(detail)) => Err(detail),
        Err(e) => Err(e.to_string()),
    }
}

/// The table a Parquet part belongs to, in a run's or a variant's layout (`ROOT/<table>[/<key>=NN]/part`,
/// ROOT holding a manifest or a variant's records); None elsewhere (a dataset export's files have schemas
/// of their own).
fn table_of(path: &Path) -> Option<Table> {
    let dir = path.parent()?;
    let (table_dir, table) = [dir, dir.parent()?]
        .into_iter()
        .find_map(|d| Some((d, Table::from_name(&d.file_name()?.to_string_lossy())?)))?;
    let root = fame_storage::RunDir::new(table_dir.parent()?);
    (root.manifest_path().exists() || root.variant_record().exists() || root.curate_record().exists()).then_some(table)
}

fn finding(root: &Path, path: &Path, problem: String) -> Finding {
    Finding { path: path.to_path_buf(), problem, repair: repair(root, path) }
}

/// How to make a bad file again, from where it lies in the run.
fn repair(root: &Path, path: &Path) -> String {
    let rel = path.strip_prefix(root).unwrap_or(path).to_string_lossy().into_owned();
    let r = root.display();
    let variant = rel.strip_prefix("variants/").and_then(|v| v.split('/').next()).map(|v| format!(" --variant {v}")).unwrap_or_default();
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    if name.ends_with(".onnx") {
        format!("export it again: `fame export {r}{variant}`")
    } else if rel.contains("evals/") {
        format!("evaluate again: `fame eval {r}{variant}`")
    } else if rel.contains("meta_buffer/") {
        format!("curate again: `fame curate {r}{variant}`, then `fame integrate {r}{variant}`")
    } else if rel.contains("checkpoints/meta/") || rel.contains("integration/") || rel.starts_with("variants/") {
        format!("integrate again: `fame integrate {r}{variant}`")
    } else if name == "metrics.json" {
        format!("compute it again: `fame metrics {r} --save`")
    } else if rel.contains("mcap/") {
        format!("write the bag again: `fame mcap {r}`")
    } else {
        "fame cannot make it again from the run: restore the run from a copy, or run it again".into()
    }
}

impl VerifyReport {
    /// The report as `fame verify` prints it: each bad file, then the counts.
    pub fn text(&self) -> String {
        let mut out = String::new();
        for f in &self.bad {
            out.push_str(&format!("BAD {}: {}\n    repair: {}\n", f.path.display(), f.problem, f.repair));
        }
        out.push_str(&format!(
            "{} files ({:.1} MiB): {} match their digests, {} have none (written before fame recorded digests, or not by fame: \
             checked by their structure alone), {} bad",
            self.files,
            self.bytes as f64 / (1 << 20) as f64,
            self.matched,
            self.unrecorded.len(),
            self.bad.len()
        ));
        if !self.leftovers.is_empty() {
            out.push_str(&format!("; {} temporary files of an unfinished writer (its next run removes them)", self.leftovers.len()));
        }
        out.push('\n');
        out
    }
}
