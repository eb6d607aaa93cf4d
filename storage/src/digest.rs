//! Digests of the files fame writes. Every directory fame commits a file into keeps a ledger,
//! `.fame.sha256`: one line `<SHA-256 in hex>  <file name>` per file, the format of `sha256sum`, so that
//! `sha256sum -c .fame.sha256` checks a directory without fame. [`crate::atomic`] records a file as it
//! commits it, and the readers check what they read against it ([`check`]): a flipped bit in a Parquet part
//! or a safetensors file is refused naming the file, where it used to be read back as other data. The
//! ledger is hidden, so pyarrow, polars and Hugging Face datasets do not take it for data.
//!
//! Parquet's own page checksums would cover parts alone; the `parquet` crate writes none (60.2: its page
//! writer leaves the CRC unset), so the ledger covers every kind of file the same way.
//!
//! A replaced file (the manifest, a record written again) is listed with its new digest beside its old one
//! until its rename has happened ([`expect`], then [`record`]): a writer killed between the two leaves the
//! old file or the new one, and either matches. A file with no line (a run written before fame recorded
//! digests, or one a killed writer committed just before its line) is read as before: [`check`] says so, and
//! `fame verify` lists it.

use std::collections::BTreeMap;
use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use sha2::{Digest, Sha256};

use crate::error::{IoContext, Result, StorageError};

/// The ledger's file name in each directory.
pub const LEDGER: &str = ".fame.sha256";

/// One process's ledger updates one at a time (another process never writes the same directory: the
/// directory's write lock).
static LEDGER_UPDATE: Mutex<()> = Mutex::new(());

/// The SHA-256 of `bytes`, in lower-case hex.
pub fn sha256(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

/// The SHA-256 of a file's contents, read a MiB at a time.
pub fn sha256_file(path: &Path) -> Result<String> {
    let mut file = fs::File::open(path).at(path)?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = file.read(&mut buf).at(path)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(hex(&hasher.finalize()))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// What a directory's ledger says of a file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Recorded {
    /// The digests the file may have (two while a replacement is under way).
    Digests(Vec<String>),
    /// The directory has a ledger without a line for the file.
    Unlisted,
    /// The directory has no ledger (written before fame recorded digests, or not by fame).
    NoLedger,
}

/// What [`check`] found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Checked {
    /// The file's digest is one its ledger records.
    Matches,
    /// Nothing to check it against ([`Recorded::Unlisted`] or [`Recorded::NoLedger`]).
    Unrecorded,
}

/// The ledger of `dir`: file name to its digests, in the order written. A ledger that is not one is an
/// error naming it.
pub fn ledger(dir: &Path) -> Result<Option<BTreeMap<String, Vec<String>>>> {
    let path = dir.join(LEDGER);
    let text = match fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).at(&path),
    };
    let mut out: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        let parsed = line.split_once("  ").filter(|(d, name)| d.len() == 64 && d.bytes().all(|b| b.is_ascii_hexdigit()) && !name.is_empty());
        let Some((digest, name)) = parsed else {
            return Err(StorageError::Corrupt { path, detail: format!("line {} is not `<sha256>  <file name>`", i + 1) });
        };
        out.entry(name.to_string()).or_default().push(digest.to_ascii_lowercase());
    }
    Ok(Some(out))
}

/// What the ledger of `path`'s directory records of it.
pub fn recorded(path: &Path) -> Result<Recorded> {
    let (dir, name) = split(path);
    Ok(match ledger(&dir)? {
        None => Recorded::NoLedger,
        Some(mut l) => l.remove(&name).map_or(Recorded::Unlisted, Recorded::Digests),
    })
}

/// Checks a file against its ledger: [`StorageError::Digest`] when it has changed since fame wrote it. A
/// file this process has checked before and that has not changed since (same inode, size and modification
/// time) is not read again: the loop's readers list a table many times per task.
pub fn check(path: &Path) -> Result<Checked> {
    let stamp = stamp(path);
    if stamp.is_some() && CHECKED.lock().unwrap_or_else(|e| e.into_inner()).get(path) == stamp.as_ref() {
        return Ok(Checked::Matches);
    }
    let checked = twice(|| match recorded(path)? {
        Recorded::Digests(d) => compare(path, &d, &sha256_file(path)?),
        _ => Ok(Checked::Unrecorded),
    })?;
    if let (Checked::Matches, Some(s)) = (checked, stamp) {
        CHECKED.lock().unwrap_or_else(|e| e.into_inner()).insert(path.to_path_buf(), s);
    }
    Ok(checked)
}

/// Files this process found matching their ledger, with what they were then.
static CHECKED: Mutex<BTreeMap<PathBuf, (u64, u64, u64, i64, i64)>> = Mutex::new(BTreeMap::new());

/// (device, inode, size, mtime seconds, mtime nanoseconds) of a file.
fn stamp(path: &Path) -> Option<(u64, u64, u64, i64, i64)> {
    use std::os::unix::fs::MetadataExt;
    let m = fs::metadata(path).ok()?;
    Some((m.dev(), m.ino(), m.size(), m.mtime(), m.mtime_nsec()))
}

/// The SHA-256 of a file, refused as [`check`] refuses when its ledger records another.
pub fn checked_sha256(path: &Path) -> Result<String> {
    let found = sha256_file(path)?;
    if let Recorded::Digests(d) = recorded(path)? {
        compare(path, &d, &found)?;
    }
    Ok(found)
}

/// [`check`] for a file already read whole into `bytes`.
pub fn check_bytes(path: &Path, bytes: &[u8]) -> Result<Checked> {
    match recorded(path)? {
        Recorded::Digests(d) => compare(path, &d, &sha256(bytes)),
        _ => Ok(Checked::Unrecorded),
    }
}

/// A file's bytes, checked against its ledger (read once more on a mismatch, as [`check`] looks twice).
pub fn read_checked(path: &Path) -> Result<Vec<u8>> {
    twice(|| {
        let bytes = fs::read(path).at(path)?;
        check_bytes(path, &bytes)?;
        Ok(bytes)
    })
}

/// `once()`, and again if it found a digest mismatch. A reader takes no lock: a file that matches no digest
/// may be one replaced under it (read before its successor's rename, the ledger after it).
fn twice<T>(once: impl Fn() -> Result<T>) -> Result<T> {
    match once() {
        Err(StorageError::Digest { .. }) => once(),
        other => other,
    }
}

/// `found` against the digests a ledger records of `path`: [`StorageError::Digest`] when it is none of them.
pub fn compare(path: &Path, recorded: &[String], found: &str) -> Result<Checked> {
    if recorded.iter().any(|d| d == found) {
        Ok(Checked::Matches)
    } else {
        Err(StorageError::Digest { path: path.to_path_buf(), recorded: recorded[0].clone(), found: found.to_string() })
    }
}

/// Removes `path`'s line from its directory's ledger (before fame removes the file: a file it writes again
/// under the name must not meet its predecessor's digest).
pub fn forget(path: &Path) -> Result<()> {
    let _one = LEDGER_UPDATE.lock().unwrap_or_else(|e| e.into_inner());
    let (dir, name) = split(path);
    let Some(mut entries) = ledger(&dir)? else { return Ok(()) };
    if entries.remove(&name).is_none() {
        return Ok(());
    }
    write_ledger(&dir, &entries)
}

/// Removes a file fame wrote, its ledger line first ([`forget`]).
pub fn remove_file(path: &Path) -> Result<()> {
    forget(path)?;
    fs::remove_file(path).at(path)
}

/// Records `digest` as the only content of `path` in its directory's ledger (after its rename).
pub(crate) fn record(path: &Path, digest: &str) -> Result<()> {
    update(path, |digests| *digests = vec![digest.to_string()])
}

/// Adds `digest` to what `path` may hold before a rename puts it there: until [`record`], the file there
/// now and the new one both match. A file with no line yet (written before digests) is listed with its own
/// digest beside the new one; a name with neither file nor line needs nothing (a kill leaves no file, or
/// one without a line).
pub(crate) fn expect(path: &Path, digest: &str) -> Result<()> {
    let listed = matches!(recorded(path)?, Recorded::Digests(_));
    let present = if !listed && path.exists() { Some(sha256_file(path)?) } else { None };
    if !listed && present.is_none() {
        return Ok(());
    }
    update(path, |digests| {
        digests.extend(present);
        if !digests.iter().any(|d| d == digest) {
            digests.insert(0, digest.to_string());
        }
    })
}

/// Records a file fame wrote by other means than [`crate::atomic`] (an MCAP file streamed into a staging
/// directory).
pub fn record_file(path: &Path) -> Result<()> {
    record(path, &sha256_file(path)?)
}

fn update(path: &Path, change: impl FnOnce(&mut Vec<String>)) -> Result<()> {
    let _one = LEDGER_UPDATE.lock().unwrap_or_else(|e| e.into_inner());
    let (dir, name) = split(path);
    let mut entries = ledger(&dir)?.unwrap_or_default();
    let digests = entries.entry(name).or_default();
    change(digests);
    write_ledger(&dir, &entries)
}

fn write_ledger(dir: &Path, entries: &BTreeMap<String, Vec<String>>) -> Result<()> {
    let mut text = String::new();
    for (name, digests) in entries {
        for d in digests {
            text.push_str(&format!("{d}  {name}\n"));
        }
    }
    // Written whole and renamed, as `atomic::write_file` does, but without a line of its own.
    let path = dir.join(LEDGER);
    let tmp = crate::layout::hidden_sibling(&path, "tmp");
    crate::durable::write_synced(&tmp, text.as_bytes())?;
    crate::durable::rename_synced(&tmp, &path)
}

/// The directory and file name of a path.
fn split(path: &Path) -> (PathBuf, String) {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    (dir, path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_written_is_recorded_and_a_changed_one_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.bin");
        crate::atomic::write_file(&path, b"first").unwrap();
        assert_eq!(recorded(&path).unwrap(), Recorded::Digests(vec![sha256(b"first")]));
        assert_eq!(check(&path).unwrap(), Checked::Matches);
        // A replacement leaves one line; a change behind fame's back is refused naming the file.
        crate::atomic::write_file(&path, b"second").unwrap();
        assert_eq!(recorded(&path).unwrap(), Recorded::Digests(vec![sha256(b"second")]));
        assert_eq!(read_checked(&path).unwrap(), b"second");
        fs::write(&path, b"secone").unwrap();
        let e = check(&path).unwrap_err().to_string();
        assert!(e.contains("a.bin") && e.contains("changed since fame wrote it"), "{e}");
        assert!(matches!(read_checked(&path), Err(StorageError::Digest { .. })), "read twice, refused");
        // While a replacement is under way, the old content and the new both match.
        expect(&path, &sha256(b"third")).unwrap();
        fs::write(&path, b"second").unwrap();
        assert_eq!(check(&path).unwrap(), Checked::Matches);
        fs::write(&path, b"third").unwrap();
        assert_eq!(check(&path).unwrap(), Checked::Matches);
        // A file fame never listed is unrecorded, and so is one in a directory without a ledger.
        fs::write(dir.path().join("b.bin"), b"x").unwrap();
        assert_eq!(check(&dir.path().join("b.bin")).unwrap(), Checked::Unrecorded);
        let other = tempfile::tempdir().unwrap();
        fs::write(other.path().join("c.bin"), b"x").unwrap();
        assert_eq!(recorded(&other.path().join("c.bin")).unwrap(), Recorded::NoLedger);
    }

    #[test]
    fn the_ledger_is_in_sha256sum_format() {
        let dir = tempfile::tempdir().unwrap();
        crate::atomic::write_file(&dir.path().join("x.json"), b"{}").unwrap();
        let text = fs::read_to_string(dir.path().join(LEDGER)).unwrap();
        // SHA-256 of `{}`.
        assert_eq!(text, "44136fa355b3678a1146ad16f7e8649e94fb4fc21fe77e8310c060f61caaff8a  x.json\n");
        fs::write(dir.path().join(LEDGER), "not a ledger\n").unwrap();
        let e = check(&dir.path().join("x.json")).unwrap_err().to_string();
        assert!(e.contains(LEDGER) && e.contains("line 1"), "{e}");
    }
}
