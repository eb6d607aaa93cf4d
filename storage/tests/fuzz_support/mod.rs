//! What the bounded fuzz harnesses share (`storage/tests/fuzz_readers.rs`, `pipeline/tests/fuzz_config.rs`):
//! a proptest runner with a fixed number of cases and a fixed seed that records every panic it meets (its
//! message, where it was raised and the frames above it), byte mutations of valid inputs, line mutations of
//! text, and structural mutations of JSON documents.
//!
//! A reader must answer every input with `Ok` or a typed error. A panic that escapes the reader fails the
//! property; proptest then shrinks the input and the failure names the smallest one it found. Panics a
//! reader catches itself (and turns into an error) are listed as `contained`, for information.
//!
//! Knobs (environment variables):
//! - `FAME_FUZZ_CASES`: cases per property instead of each property's own count;
//! - `FAME_FUZZ_SEED`: the seed of the generator (a fixed one by default, so a run is reproducible);
//! - `FAME_FUZZ_KEEP_GOING=1`: do not stop and shrink at the first panic; run every case, list every
//!   distinct panic, then fail if there was any (to find all of them in one run);
//! - `FAME_FUZZ_TRACE=FILE`: write each input's description to FILE before running it (what was running
//!   when the process died, for a reader that aborts instead of panicking);
//! - `FAME_FUZZ_SKIP_CASES=N`: generate but do not run the first N cases (to go on past one that aborted);
//! - `FAME_FUZZ_FINDINGS=FILE`: append each new distinct panic to FILE as it is met (kept when the process
//!   dies later).
#![allow(dead_code)]

use std::backtrace::Backtrace;
use std::cell::{Cell, RefCell};
use std::collections::BTreeMap;
use std::fmt::Debug;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Mutex, Once};

use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestRng, TestRunner};

// ---------------------------------------------------------------------------------------------------------
// Panic capture.

/// One panic: its message, the `file:line:col` it was raised at, and the stack above it.
pub struct PanicRecord {
    pub message: String,
    pub location: String,
    pub backtrace: Option<Backtrace>,
}

thread_local! {
    static ACTIVE: Cell<bool> = const { Cell::new(false) };
    static RECORDS: RefCell<Vec<PanicRecord>> = const { RefCell::new(Vec::new()) };
}

/// Panics on other threads (a reader's worker pool, polars') while some [`catch`] runs: printed as usual
/// and kept, so that a panic resumed on the calling thread (`resume_unwind` does not run the hook) still
/// has its location.
static CATCHING: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
static FOREIGN: Mutex<Vec<PanicRecord>> = Mutex::new(Vec::new());

fn install_hook() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if ACTIVE.with(|a| a.get()) {
                let message = info.payload_as_str().unwrap_or("<non-string panic payload>").to_string();
                let location = info
                    .location()
                    .map(|l| format!("{}:{}:{}", l.file(), l.line(), l.column()))
                    .unwrap_or_else(|| "<unknown>".into());
                let backtrace = Some(Backtrace::force_capture());
                RECORDS.with(|r| r.borrow_mut().push(PanicRecord { message, location, backtrace }));
            } else {
                if CATCHING.load(std::sync::atomic::Ordering::SeqCst) > 0 {
                    let message = format!(
                        "{} (on thread `{}`)",
                        info.payload_as_str().unwrap_or("<non-string panic payload>"),
                        std::thread::current().name().unwrap_or("<unnamed>")
                    );
                    let location = info
                        .location()
                        .map(|l| format!("{}:{}:{}", l.file(), l.line(), l.column()))
                        .unwrap_or_else(|| "<unknown>".into());
                    let record = PanicRecord { message, location, backtrace: Some(Backtrace::force_capture()) };
                    FOREIGN.lock().unwrap_or_else(|e| e.into_inner()).push(record);
                }
                previous(info)
            }
        }));
    });
}

/// What running a closure under [`catch`] gave: its value or the panic that escaped it, and the panics
/// raised and caught inside it.
pub struct Caught<T> {
    pub value: Result<T, PanicRecord>,
    pub contained: Vec<PanicRecord>,
}

/// Runs `f`, catching a panic, and records every panic raised on this thread meanwhile (silently: the
/// default hook does not print them).
pub fn catch<T>(f: impl FnOnce() -> T) -> Caught<T> {
    install_hook();
    RECORDS.with(|r| r.borrow_mut().clear());
    let was = ACTIVE.with(|a| a.replace(true));
    CATCHING.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
    let result = catch_unwind(AssertUnwindSafe(f));
    CATCHING.fetch_sub(1, std::sync::atomic::Ordering::SeqCst);
    ACTIVE.with(|a| a.set(was));
    let mut records = RECORDS.with(|r| std::mem::take(&mut *r.borrow_mut()));
    let foreign = std::mem::take(&mut *FOREIGN.lock().unwrap_or_else(|e| e.into_inner()));
    match result {
        Ok(v) => {
            records.extend(foreign);
            Caught { value: Ok(v), contained: records }
        }
        Err(payload) => {
            // The escaping panic is the last raised on this thread, or else one resumed from another thread.
            let mut foreign = foreign;
            let last = records.pop().or_else(|| foreign.pop()).unwrap_or_else(|| PanicRecord {
                message: payload
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| payload.downcast_ref::<String>().cloned())
                    .unwrap_or_default(),
                location: "<unknown>".into(),
                backtrace: None,
            });
            records.extend(foreign);
            Caught { value: Err(last), contained: records }
        }
    }
}

/// The frames of a backtrace above the panic machinery, as `name <- caller <- ...` (symbol names only: the
/// release profile has no line tables).
fn frames(bt: &Backtrace) -> String {
    let text = bt.to_string();
    let mut names = Vec::new();
    for line in text.lines() {
        let t = line.trim_start();
        let Some((n, name)) = t.split_once(": ") else { continue };
        if n.is_empty() || !n.bytes().all(|b| b.is_ascii_digit()) {
            continue;
        }
        let skip = ["std::", "core::", "alloc::", "<std::", "<core::", "<alloc::", "rust_begin_unwind", "__rust", "proptest::", "<proptest"];
        if skip.iter().any(|s| name.starts_with(s)) || name.contains("fuzz_support::") {
            continue;
        }
        let ours = name.contains("fuzz_readers::") || name.contains("fuzz_config::");
        // Strip the hash suffix of legacy-mangled names.
        let name = match name.rfind("::h") {
            Some(i) if name.len() - i == 19 => &name[..i],
            _ => name,
        };
        names.push(name.to_string());
        // Up to the test's own frame: what lies above it is the reader and its dependencies.
        if ours || names.len() == 10 {
            break;
        }
    }
    names.join("\n        <- ")
}

// ---------------------------------------------------------------------------------------------------------
// Findings.

/// A distinct panic met by a property.
pub struct Finding {
    pub target: String,
    pub escaped: bool,
    pub message: String,
    pub location: String,
    pub frames: String,
    pub count: usize,
    /// The shortest description of an input that raised it.
    pub example: String,
}

static FINDINGS: Mutex<Vec<Finding>> = Mutex::new(Vec::new());
static NOTES: Mutex<BTreeMap<(String, String), (usize, String)>> = Mutex::new(BTreeMap::new());

fn normalise(message: &str) -> String {
    let mut out = String::new();
    let mut digits = false;
    for c in message.chars().take(160) {
        if c.is_ascii_digit() {
            if !digits {
                out.push('#');
            }
            digits = true;
        } else {
            digits = false;
            out.push(c);
        }
    }
    out
}

fn record(target: &str, escaped: bool, p: &PanicRecord, example: &dyn Fn() -> String) {
    let mut all = FINDINGS.lock().unwrap_or_else(|e| e.into_inner());
    let key = normalise(&p.message);
    let ex = example();
    let ex = if ex.len() > 3000 { format!("{}... ({} chars)", &ex[..ex.floor_char_boundary(3000)], ex.len()) } else { ex };
    if let Some(f) = all
        .iter_mut()
        .find(|f| f.target == target && f.escaped == escaped && f.location == p.location && normalise(&f.message) == key)
    {
        f.count += 1;
        if ex.len() < f.example.len() {
            f.example = ex;
        }
        return;
    }
    let frames = p.backtrace.as_ref().map(frames).unwrap_or_default();
    if let Some(file) = std::env::var_os("FAME_FUZZ_FINDINGS") {
        use std::io::Write;
        if let Ok(mut f) = std::fs::OpenOptions::new().create(true).append(true).open(file) {
            let _ = writeln!(
                f,
                "[{target}] {} {} at {}\n    frames: {}\n    input: {ex}",
                if escaped { "PANIC" } else { "contained panic" },
                p.message,
                p.location,
                frames
            );
        }
    }
    all.push(Finding {
        target: target.into(),
        escaped,
        message: p.message.clone(),
        location: p.location.clone(),
        frames,
        count: 1,
        example: ex,
    });
}

/// Records something odd that is not a panic (an input accepted that should not be, say): listed at the end
/// of the property, never a failure.
pub fn note(target: &str, what: impl Into<String>, example: impl FnOnce() -> String) {
    let mut notes = NOTES.lock().unwrap_or_else(|e| e.into_inner());
    let entry = notes.entry((target.to_string(), what.into())).or_insert_with(|| (0, String::new()));
    if entry.0 == 0 {
        let ex = example();
        entry.1 = if ex.len() > 600 { format!("{}...", &ex[..ex.floor_char_boundary(600)]) } else { ex };
    }
    entry.0 += 1;
}

/// The notes of a target, as (what, count, example).
pub fn notes_of(target: &str) -> Vec<(String, usize, String)> {
    let notes = NOTES.lock().unwrap_or_else(|e| e.into_inner());
    notes.iter().filter(|((t, _), _)| t == target).map(|((_, w), (n, e))| (w.clone(), *n, e.clone())).collect()
}

/// The report of a target's findings, escaped panics first.
pub fn report(target: &str) -> (usize, String) {
    let all = FINDINGS.lock().unwrap_or_else(|e| e.into_inner());
    let mut out = String::new();
    let mut escaped = 0;
    for esc in [true, false] {
        for f in all.iter().filter(|f| f.target == target && f.escaped == esc) {
            if esc {
                escaped += 1;
            }
            out.push_str(&format!(
                "\n  [{}] {} x{}\n    message:  {}\n    location: {}\n    frames:   {}\n    input:    {}\n",
                target,
                match (esc, f.message.contains("(on thread `")) {
                    (true, _) => "PANIC (escaped the reader)",
                    (false, true) => "panic on a worker thread (what the caller's panic or error came from)",
                    (false, false) => "panic contained by the reader (became an error)",
                },
                f.count,
                f.message.replace('\n', "\n              "),
                f.location,
                if f.frames.is_empty() { "<none>".into() } else { f.frames.clone() },
                f.example
            ));
        }
    }
    for (what, n, example) in notes_of(target) {
        out.push_str(&format!("\n  [{target}] note x{n}: {what}\n    e.g. {example}\n"));
    }
    (escaped, out)
}

// ---------------------------------------------------------------------------------------------------------
// The runner.

fn env_u64(name: &str) -> Option<u64> {
    std::env::var(name).ok().and_then(|v| v.trim().parse().ok())
}

pub fn keep_going() -> bool {
    std::env::var("FAME_FUZZ_KEEP_GOING").is_ok_and(|v| !v.is_empty() && v != "0")
}

/// Runs a property over `cases` inputs of `strategy`. `body` returns the outcome's category (tallied and
/// printed) or a violation of the property (a failure); a panic out of `body` is a failure. `describe` says
/// what an input is, for the report.
pub fn run<S, B, D>(target: &str, cases: u32, strategy: S, body: B, describe: D)
where
    S: Strategy,
    S::Value: Debug,
    B: Fn(&S::Value) -> Result<&'static str, String>,
    D: Fn(&S::Value) -> String,
{
    let cases = env_u64("FAME_FUZZ_CASES").map(|c| c as u32).unwrap_or(cases);
    let seed = env_u64("FAME_FUZZ_SEED").unwrap_or(0x00FA_3E5E_ED00_0001);
    // One stream per target, so that adding a target does not change the inputs of the others.
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    for (i, b) in target.bytes().enumerate() {
        key[8 + i % 24] ^= b.rotate_left(i as u32 % 7);
    }
    let config = Config {
        cases,
        failure_persistence: None,
        max_shrink_iters: 2000,
        max_shrink_time: 60_000,
        max_global_rejects: cases * 4,
        ..Config::default()
    };
    let mut runner = TestRunner::new_with_rng(config, TestRng::from_seed(RngAlgorithm::ChaCha, &key));
    let keep = keep_going();
    let calls = Cell::new(0usize);
    let tally: RefCell<BTreeMap<&'static str, usize>> = RefCell::new(BTreeMap::new());
    let started = std::time::Instant::now();
    let trace = std::env::var_os("FAME_FUZZ_TRACE").map(std::path::PathBuf::from);
    let skip = env_u64("FAME_FUZZ_SKIP_CASES").unwrap_or(0) as usize;
    let result = runner.run(&strategy, |value| {
        calls.set(calls.get() + 1);
        if calls.get() <= skip {
            *tally.borrow_mut().entry("skipped (FAME_FUZZ_SKIP_CASES)").or_default() += 1;
            return Ok(());
        }
        if let Some(t) = &trace {
            let _ = std::fs::write(t, format!("[{target}] case {}: {}\n", calls.get(), describe(&value)));
        }
        let caught = catch(|| body(&value));
        for c in &caught.contained {
            record(target, false, c, &|| describe(&value));
        }
        match caught.value {
            Ok(Ok(outcome)) => {
                *tally.borrow_mut().entry(outcome).or_default() += 1;
                Ok(())
            }
            Ok(Err(violation)) => Err(TestCaseError::fail(violation)),
            Err(p) => {
                record(target, true, &p, &|| describe(&value));
                *tally.borrow_mut().entry("PANIC").or_default() += 1;
                if keep {
                    Ok(())
                } else {
                    Err(TestCaseError::fail(format!("panic at {}: {}\n  input: {}", p.location, p.message, describe(&value))))
                }
            }
        }
    });
    let (escaped, text) = report(target);
    let shrinking = if result.is_err() { " (the run stopped at a failure and shrank it: the count includes the shrink steps)" } else { "" };
    eprintln!(
        "[fuzz] {target}: {} cases in {:.2} s{shrinking}; outcomes {:?}; seed {seed:#x}{}",
        calls.get(),
        started.elapsed().as_secs_f64(),
        tally.borrow(),
        if text.is_empty() { String::new() } else { format!("\n{text}") }
    );
    if let Err(e) = result {
        panic!("{target}: {e}\n{text}");
    }
    assert!(escaped == 0, "{target}: {escaped} distinct panics escaped the readers (FAME_FUZZ_KEEP_GOING run)\n{text}");
}

/// Puts `bytes` at `path` as a new file (written beside it, renamed over it): a reader that still maps the
/// previous file (polars does, from worker tasks that outlive a failed query) keeps its old pages instead of
/// faulting on a file truncated under it.
pub fn replace_file(path: &std::path::Path, bytes: &[u8]) {
    let tmp = path.with_file_name(format!(".{}.fuzz-tmp", path.file_name().unwrap().to_string_lossy()));
    std::fs::write(&tmp, bytes).unwrap();
    std::fs::rename(&tmp, path).unwrap();
}

// ---------------------------------------------------------------------------------------------------------
// Byte mutations.

/// A position in a buffer: from the start (scaled to its length) or a distance from its end (where the
/// footers of Parquet files lie).
#[derive(Clone, Debug)]
pub enum At {
    Start(Index),
    End(u16),
}

impl At {
    /// A position in `0..len` (0 when empty).
    pub fn resolve(&self, len: usize) -> usize {
        if len == 0 {
            return 0;
        }
        match self {
            At::Start(i) => i.index(len),
            At::End(k) => len - 1 - (*k as usize % len),
        }
    }
}

pub fn at() -> impl Strategy<Value = At> {
    prop_oneof![3 => any::<Index>().prop_map(At::Start), 2 => (0u16..700).prop_map(At::End), 1 => (0u16..12).prop_map(At::End)]
}

/// Integers that lengths, offsets and counts are made of, and that break them.
pub const INTERESTING: &[u64] = &[
    0,
    1,
    2,
    3,
    4,
    7,
    8,
    15,
    16,
    0x7f,
    0x80,
    0xff,
    0x100,
    0x3ff,
    0x7fff,
    0x8000,
    0xffff,
    0x1_0000,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_fffe,
    0xffff_ffff,
    0x1_0000_0000,
    0x7fff_ffff_ffff_ffff,
    0x8000_0000_0000_0000,
    0xffff_ffff_ffff_fffe,
    0xffff_ffff_ffff_ffff,
];

pub fn interesting_u64() -> impl Strategy<Value = u64> {
    prop_oneof![3 => proptest::sample::select(INTERESTING), 1 => any::<u64>(), 1 => 0u64..4096]
}

#[derive(Clone, Debug)]
pub enum Mutation {
    Flip { at: At, bit: u8 },
    Byte { at: At, value: u8 },
    /// Writes the low `width` bytes of `value` (1, 2, 4 or 8), little- or big-endian.
    Int { at: At, width: u8, value: u64, big_endian: bool },
    Truncate { keep: Index },
    Insert { at: At, bytes: Vec<u8> },
    Delete { at: At, len: u16 },
    Overwrite { at: At, bytes: Vec<u8> },
    /// Copies `len` bytes from `from` and inserts them at `to`.
    Repeat { from: At, len: u16, to: At },
}

pub fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        4 => (at(), 0u8..8).prop_map(|(at, bit)| Mutation::Flip { at, bit }),
        3 => (at(), prop_oneof![Just(0u8), Just(0xff), Just(0x7f), Just(0x80), any::<u8>()]).prop_map(|(at, value)| Mutation::Byte { at, value }),
        3 => (at(), proptest::sample::select(vec![1u8, 2, 4, 8]), interesting_u64(), any::<bool>())
            .prop_map(|(at, width, value, big_endian)| Mutation::Int { at, width, value, big_endian }),
        1 => any::<Index>().prop_map(|keep| Mutation::Truncate { keep }),
        1 => (at(), proptest::collection::vec(any::<u8>(), 1..24)).prop_map(|(at, bytes)| Mutation::Insert { at, bytes }),
        1 => (at(), prop_oneof![1u16..8, 1u16..400]).prop_map(|(at, len)| Mutation::Delete { at, len }),
        2 => (at(), proptest::collection::vec(any::<u8>(), 1..16)).prop_map(|(at, bytes)| Mutation::Overwrite { at, bytes }),
        1 => (at(), 1u16..200, at()).prop_map(|(from, len, to)| Mutation::Repeat { from, len, to }),
    ]
}

/// One mutation half the time (most reach furthest alone), else up to `max`.
pub fn mutations(max: usize) -> impl Strategy<Value = Vec<Mutation>> {
    prop_oneof![proptest::collection::vec(mutation(), 1..=1), proptest::collection::vec(mutation(), 1..=max.max(1))]
}

pub fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    let len = bytes.len();
    match m {
        Mutation::Flip { at, bit } => {
            if len > 0 {
                bytes[at.resolve(len)] ^= 1 << (bit % 8);
            }
        }
        Mutation::Byte { at, value } => {
            if len > 0 {
                bytes[at.resolve(len)] = *value;
            }
        }
        Mutation::Int { at, width, value, big_endian } => {
            let w = *width as usize;
            let le = value.to_le_bytes();
            let be = value.to_be_bytes();
            let src: Vec<u8> = if *big_endian { be[8 - w..].to_vec() } else { le[..w].to_vec() };
            let p = at.resolve(len);
            for (i, b) in src.into_iter().enumerate() {
                if p + i < len {
                    bytes[p + i] = b;
                }
            }
        }
        Mutation::Truncate { keep } => bytes.truncate(keep.index(len + 1)),
        Mutation::Insert { at, bytes: b } => {
            let p = at.resolve(len + 1);
            bytes.splice(p..p, b.iter().copied());
        }
        Mutation::Delete { at, len: n } => {
            if len > 0 {
                let p = at.resolve(len);
                let end = (p + *n as usize).min(len);
                bytes.drain(p..end);
            }
        }
        Mutation::Overwrite { at, bytes: b } => {
            let p = at.resolve(len);
            for (i, x) in b.iter().enumerate() {
                if p + i < len {
                    bytes[p + i] = *x;
                } else {
                    bytes.push(*x);
                }
            }
        }
        Mutation::Repeat { from, len: n, to } => {
            if len > 0 {
                let p = from.resolve(len);
                let chunk: Vec<u8> = bytes[p..(p + *n as usize).min(len)].to_vec();
                let q = to.resolve(len + 1);
                bytes.splice(q..q, chunk);
            }
        }
    }
}

/// `bytes` with `ms` applied in order.
pub fn mutated(bytes: &[u8], ms: &[Mutation]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for m in ms {
        apply(&mut b, m);
    }
    b
}

/// The mutations as they land on `bytes`: resolved offsets, for reports.
pub fn describe_mutations(bytes: &[u8], ms: &[Mutation]) -> String {
    let mut b = bytes.to_vec();
    let mut out = Vec::new();
    for m in ms {
        let len = b.len();
        let d = match m {
            Mutation::Flip { at, bit } => format!("flip bit {} of byte {} (of {len})", bit % 8, at.resolve(len)),
            Mutation::Byte { at, value } => format!("byte {} (of {len}) := {value:#04x}", at.resolve(len)),
            Mutation::Int { at, width, value, big_endian } => format!(
                "{}-byte {} int at {} (of {len}) := {value:#x}",
                width,
                if *big_endian { "BE" } else { "LE" },
                at.resolve(len)
            ),
            Mutation::Truncate { keep } => format!("truncate to {} of {len} bytes", keep.index(len + 1)),
            Mutation::Insert { at, bytes } => format!("insert {:02x?} at {} (of {len})", bytes, at.resolve(len + 1)),
            Mutation::Delete { at, len: n } => format!("delete {} bytes at {} (of {len})", n, at.resolve(len)),
            Mutation::Overwrite { at, bytes } => format!("overwrite {:02x?} at {} (of {len})", bytes, at.resolve(len)),
            Mutation::Repeat { from, len: n, to } => {
                format!("copy {} bytes from {} to {} (of {len})", n, from.resolve(len), to.resolve(len + 1))
            }
        };
        out.push(d);
        apply(&mut b, m);
    }
    out.join("; ")
}

// ---------------------------------------------------------------------------------------------------------
// Line mutations of text.

#[derive(Clone, Debug)]
pub enum LineOp {
    Delete(Index),
    Duplicate(Index),
    Swap(Index, Index),
    Move(Index, Index),
}

pub fn line_op() -> impl Strategy<Value = LineOp> {
    prop_oneof![
        any::<Index>().prop_map(LineOp::Delete),
        any::<Index>().prop_map(LineOp::Duplicate),
        (any::<Index>(), any::<Index>()).prop_map(|(a, b)| LineOp::Swap(a, b)),
        (any::<Index>(), any::<Index>()).prop_map(|(a, b)| LineOp::Move(a, b)),
    ]
}

pub fn apply_line_op(text: &str, op: &LineOp) -> String {
    let mut lines: Vec<&str> = text.lines().collect();
    if lines.is_empty() {
        return text.to_string();
    }
    let n = lines.len();
    match op {
        LineOp::Delete(i) => {
            lines.remove(i.index(n));
        }
        LineOp::Duplicate(i) => {
            let k = i.index(n);
            lines.insert(k, lines[k]);
        }
        LineOp::Swap(a, b) => lines.swap(a.index(n), b.index(n)),
        LineOp::Move(a, b) => {
            let l = lines.remove(a.index(n));
            lines.insert(b.index(n), l);
        }
    }
    let mut out = lines.join("\n");
    out.push('\n');
    out
}

// ---------------------------------------------------------------------------------------------------------
// Structural mutations of JSON.

pub mod json {
    use super::*;
    use serde_json::{Map, Value};

    /// A value put into a document. `Raw` is spliced in as text: numbers JSON has but `serde_json::Value`
    /// cannot hold (1e999, 2^64), or nesting deeper than the parser allows.
    #[derive(Clone, Debug)]
    pub enum Atom {
        Null,
        Bool(bool),
        Int(i64),
        UInt(u64),
        Float(f64),
        Str(String),
        Raw(String),
        EmptyArray,
        EmptyObject,
    }

    pub fn atom() -> impl Strategy<Value = Atom> {
        let strings = proptest::sample::select(vec![
            "", "x", " ", "pending", "running", "complete", "failed", "fast", "meta", "fresh", "random", "dqn", "sac", "ppo",
            "discrete", "box", "bool", "u8", "f32", "inf", "-inf", "nan", "NaN", "F32", "F64", "I64", "U8", "BF16", "F16",
            "BOOL", "I8", "U64", "F8_E4M3", "C64", "\u{0}", "é", "task=00", "../../etc", "minatar/breakout", "1",
        ])
        .prop_map(|s| Atom::Str(s.to_string()));
        let raws = proptest::sample::select(vec![
            "1e999", "-1e999", "18446744073709551616", "-9223372036854775809", "1e-999", "-0", "0.0", "1.0e2", "1E400",
            "340282366920938463463374607431768211456", "123456789012345678901234567890", "4294967296", "65536", "65535",
            "-1", "-65536", "0.5", "1.5e300",
        ])
        .prop_map(|s| Atom::Raw(s.to_string()));
        prop_oneof![
            1 => Just(Atom::Null),
            1 => any::<bool>().prop_map(Atom::Bool),
            2 => proptest::sample::select(super::INTERESTING).prop_map(Atom::UInt),
            1 => any::<u64>().prop_map(Atom::UInt),
            2 => prop_oneof![Just(-1i64), Just(i64::MIN), Just(-65536), Just(i32::MIN as i64), any::<i64>()].prop_map(Atom::Int),
            1 => prop_oneof![Just(1e308), Just(-1e308), Just(0.5), Just(-0.0), Just(1e-320), Just(f64::MAX), any::<f64>().prop_filter("finite", |f| f.is_finite())].prop_map(Atom::Float),
            3 => strings,
            1 => "[ -~]{0,12}".prop_map(Atom::Str),
            1 => (1usize..20_000).prop_map(|n| Atom::Str("a".repeat(n))),
            3 => raws,
            1 => (100usize..400).prop_map(|n| Atom::Raw(format!("{}{}", "[".repeat(n), "]".repeat(n)))),
            1 => Just(Atom::EmptyArray),
            1 => Just(Atom::EmptyObject),
        ]
    }

    #[derive(Clone, Debug)]
    pub enum JsonOp {
        Replace { node: Index, with: Atom },
        Remove { node: Index },
        /// An array or object made empty.
        Empty { node: Index },
        AddKey { node: Index, key: String, with: Atom },
        /// An array element repeated.
        Duplicate { node: Index },
        Swap { a: Index, b: Index },
        Wrap { node: Index },
    }

    pub fn op() -> impl Strategy<Value = JsonOp> {
        let key = prop_oneof![
            proptest::sample::select(vec!["format_version", "position", "steps", "__metadata__", "dtype", "shape", "data_offsets", "x", ""]).prop_map(String::from),
            "[a-z_]{1,8}",
        ];
        prop_oneof![
            6 => (any::<Index>(), atom()).prop_map(|(node, with)| JsonOp::Replace { node, with }),
            2 => any::<Index>().prop_map(|node| JsonOp::Remove { node }),
            1 => any::<Index>().prop_map(|node| JsonOp::Empty { node }),
            1 => (any::<Index>(), key, atom()).prop_map(|(node, key, with)| JsonOp::AddKey { node, key, with }),
            1 => any::<Index>().prop_map(|node| JsonOp::Duplicate { node }),
            1 => (any::<Index>(), any::<Index>()).prop_map(|(a, b)| JsonOp::Swap { a, b }),
            1 => any::<Index>().prop_map(|node| JsonOp::Wrap { node }),
        ]
    }

    #[derive(Clone, Debug, PartialEq)]
    enum Seg {
        Key(String),
        Idx(usize),
    }

    fn paths(v: &Value, here: &mut Vec<Seg>, out: &mut Vec<Vec<Seg>>) {
        out.push(here.clone());
        match v {
            Value::Array(a) => {
                for (i, x) in a.iter().enumerate() {
                    here.push(Seg::Idx(i));
                    paths(x, here, out);
                    here.pop();
                }
            }
            Value::Object(m) => {
                for (k, x) in m {
                    here.push(Seg::Key(k.clone()));
                    paths(x, here, out);
                    here.pop();
                }
            }
            _ => {}
        }
    }

    fn get_mut<'v>(v: &'v mut Value, path: &[Seg]) -> Option<&'v mut Value> {
        let mut cur = v;
        for s in path {
            cur = match (s, cur) {
                (Seg::Key(k), Value::Object(m)) => m.get_mut(k)?,
                (Seg::Idx(i), Value::Array(a)) => a.get_mut(*i)?,
                _ => return None,
            };
        }
        Some(cur)
    }

    struct Raws(Vec<String>);

    impl Raws {
        fn value(&mut self, a: &Atom) -> Value {
            match a {
                Atom::Null => Value::Null,
                Atom::Bool(b) => Value::Bool(*b),
                Atom::Int(i) => Value::from(*i),
                Atom::UInt(u) => Value::from(*u),
                Atom::Float(f) => serde_json::Number::from_f64(*f).map(Value::Number).unwrap_or(Value::Null),
                Atom::Str(s) => Value::String(s.clone()),
                Atom::Raw(r) => {
                    self.0.push(r.clone());
                    Value::String(format!("@@RAW{}@@", self.0.len() - 1))
                }
                Atom::EmptyArray => Value::Array(Vec::new()),
                Atom::EmptyObject => Value::Object(Map::new()),
            }
        }
    }

    /// The document with `ops` applied, as text (pretty when `pretty`).
    pub fn apply_ops(doc: &Value, ops: &[JsonOp], pretty: bool) -> String {
        let mut v = doc.clone();
        let mut raws = Raws(Vec::new());
        for op in ops {
            let mut all = Vec::new();
            paths(&v, &mut Vec::new(), &mut all);
            let pick = |i: &Index| all[i.index(all.len())].clone();
            match op {
                JsonOp::Replace { node, with } => {
                    let p = pick(node);
                    let new = raws.value(with);
                    if let Some(x) = get_mut(&mut v, &p) {
                        *x = new;
                    }
                }
                JsonOp::Remove { node } => {
                    let p = pick(node);
                    match p.split_last() {
                        None => v = Value::Null,
                        Some((last, parent)) => match (last, get_mut(&mut v, parent)) {
                            (Seg::Key(k), Some(Value::Object(m))) => {
                                m.remove(k);
                            }
                            (Seg::Idx(i), Some(Value::Array(a))) if *i < a.len() => {
                                a.remove(*i);
                            }
                            _ => {}
                        },
                    }
                }
                JsonOp::Empty { node } => match get_mut(&mut v, &pick(node)) {
                    Some(Value::Array(a)) => a.clear(),
                    Some(Value::Object(m)) => m.clear(),
                    Some(Value::String(s)) => s.clear(),
                    _ => {}
                },
                JsonOp::AddKey { node, key, with } => {
                    let new = raws.value(with);
                    match get_mut(&mut v, &pick(node)) {
                        Some(Value::Object(m)) => {
                            m.insert(key.clone(), new);
                        }
                        Some(Value::Array(a)) => a.push(new),
                        _ => {}
                    }
                }
                JsonOp::Duplicate { node } => {
                    let p = pick(node);
                    if let Some((Seg::Idx(i), parent)) = p.split_last() {
                        if let Some(Value::Array(a)) = get_mut(&mut v, parent) {
                            if *i < a.len() {
                                let x = a[*i].clone();
                                a.insert(*i, x);
                            }
                        }
                    }
                }
                JsonOp::Swap { a, b } => {
                    let (pa, pb) = (pick(a), pick(b));
                    let prefix = |x: &[Seg], y: &[Seg]| x.len() <= y.len() && y[..x.len()] == *x;
                    if !prefix(&pa, &pb) && !prefix(&pb, &pa) {
                        let va = get_mut(&mut v, &pa).cloned();
                        let vb = get_mut(&mut v, &pb).cloned();
                        if let (Some(va), Some(vb)) = (va, vb) {
                            *get_mut(&mut v, &pa).unwrap() = vb;
                            *get_mut(&mut v, &pb).unwrap() = va;
                        }
                    }
                }
                JsonOp::Wrap { node } => {
                    if let Some(x) = get_mut(&mut v, &pick(node)) {
                        let inner = x.take();
                        *x = Value::Array(vec![inner]);
                    }
                }
            }
        }
        let mut text = if pretty { serde_json::to_string_pretty(&v).unwrap() } else { serde_json::to_string(&v).unwrap() };
        for (i, r) in raws.0.iter().enumerate() {
            text = text.replace(&format!("\"@@RAW{i}@@\""), r);
        }
        text
    }
}

// ---------------------------------------------------------------------------------------------------------
// Base64 (the encoding of Parquet's `ARROW:schema` metadata).

const B64: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";

pub fn base64_encode(data: &[u8]) -> String {
    let mut out = String::with_capacity(data.len().div_ceil(3) * 4);
    for chunk in data.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for i in 0..4 {
            if i <= chunk.len() {
                out.push(B64[(n >> (18 - 6 * i)) as usize & 63] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

pub fn base64_decode(text: &str) -> Option<Vec<u8>> {
    let mut out = Vec::new();
    let mut acc = 0u32;
    let mut bits = 0;
    for c in text.bytes().filter(|&c| c != b'=') {
        let v = B64.iter().position(|&x| x == c)? as u32;
        acc = acc << 6 | v;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
            acc &= (1 << bits) - 1;
        }
    }
    Some(out)
}
