//! Bounded fuzzing of the MCAP reader (`fame_storage::mcap::read`): whatever bytes a bag holds, reading it
//! back into steps and episodes answers `Ok` or a typed error, never a panic (nor an abort: a reader that
//! sizes a buffer from the bag's own metadata must not ask for more memory than exists).
//!
//! The inputs are bags written by `mcap::export` from small runs, as exported (zstd chunks) and rewritten
//! uncompressed, mutated bytewise; bags whose channel metadata (the spaces, the table) or one message's CDR
//! bytes are mutated and rewritten as a valid MCAP file; and random bytes. A separate test binary from
//! `fuzz_readers.rs`, so that an abort here does not hide those results.

mod common;
mod fuzz_support;

use std::collections::BTreeMap;
use std::fs;
use std::io::Cursor;
use std::sync::OnceLock;

use proptest::prelude::*;
use proptest::sample::Index;

use common::*;
use fame_storage::schema::{META_SPACES, META_TABLE};
use fame_storage::{mcap, BatchRows, EpisodeRow, StepRow, Table, WriterOptions};
use fuzz_support::json::{self, JsonOp};
use fuzz_support::{describe_mutations, mutated, mutations, Mutation};

struct Seed {
    name: String,
    bytes: Vec<u8>,
}

/// One message of a bag, as plain data.
#[derive(Clone)]
struct Msg {
    topic: String,
    schema: (String, String, Vec<u8>),
    encoding: String,
    metadata: BTreeMap<String, String>,
    sequence: u32,
    time: u64,
    data: Vec<u8>,
}

fn messages(bytes: &[u8]) -> Vec<Msg> {
    ::mcap::MessageStream::new(bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            let s = m.channel.schema.as_ref().unwrap();
            Msg {
                topic: m.channel.topic.clone(),
                schema: (s.name.clone(), s.encoding.clone(), s.data.to_vec()),
                encoding: m.channel.message_encoding.clone(),
                metadata: m.channel.metadata.clone(),
                sequence: m.sequence,
                time: m.log_time,
                data: m.data.to_vec(),
            }
        })
        .collect()
}

/// A bag of `msgs`, uncompressed, in small chunks.
fn write_bag(msgs: &[Msg]) -> Vec<u8> {
    let mut w = ::mcap::WriteOptions::new().profile("ros2").compression(None).chunk_size(Some(2048)).create(Cursor::new(Vec::new())).unwrap();
    let mut channels: BTreeMap<(String, String), u16> = BTreeMap::new();
    for m in msgs {
        let key = (m.topic.clone(), serde_json::to_string(&m.metadata).unwrap());
        let id = match channels.get(&key) {
            Some(id) => *id,
            None => {
                let schema = w.add_schema(&m.schema.0, &m.schema.1, &m.schema.2).unwrap();
                let id = w.add_channel(schema, &m.topic, &m.encoding, &m.metadata).unwrap();
                channels.insert(key, id);
                id
            }
        };
        let header = ::mcap::records::MessageHeader { channel_id: id, sequence: m.sequence, log_time: m.time, publish_time: m.time };
        w.write_to_known_channel(&header, &m.data).unwrap();
    }
    w.finish().unwrap();
    w.into_inner().into_inner()
}

fn tiny_spaces() -> fame_storage::Spaces {
    use fame_storage::{Dtype, Space};
    fame_storage::Spaces {
        observation: Space::Box { shape: vec![3], dtype: Dtype::U8, low: 0.into(), high: 255.into() },
        action: Space::Discrete { n: 4 },
    }
}

fn seeds() -> &'static [Seed] {
    static SEEDS: OnceLock<Vec<Seed>> = OnceLock::new();
    SEEDS.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let mut out = Vec::new();
        for (label, spaces, steps) in [("tiny-u8", tiny_spaces(), 12), ("metaworld", metaworld_spaces(), 6), ("minatar", minatar_spaces(), 4)] {
            let run = write_run(&dir.path().join(label), &spaces, &generate_steps(&spaces, 1, steps, 3), WriterOptions::default());
            let summary = mcap::export(&run, None).unwrap();
            let bytes = fs::read(&summary.path).unwrap();
            let uncompressed = write_bag(&messages(&bytes));
            out.push(Seed { name: format!("{label}/{steps} steps/zstd"), bytes });
            out.push(Seed { name: format!("{label}/{steps} steps/uncompressed"), bytes: uncompressed });
        }
        out
    })
}

#[derive(Clone, Debug)]
enum BagInput {
    Bytes { seed: Index, mutations: Vec<Mutation> },
    /// One channel's metadata changed: `fame:spaces` by JSON operations, or a key's text bytewise.
    Spaces { seed: Index, topic: Index, ops: Vec<JsonOp> },
    MetaText { seed: Index, topic: Index, key: Index, mutations: Vec<Mutation> },
    /// One message's CDR bytes mutated.
    Message { seed: Index, message: Index, mutations: Vec<Mutation> },
    Random(Vec<u8>),
}

fn bag_input() -> impl Strategy<Value = BagInput> {
    prop_oneof![
        4 => (any::<Index>(), mutations(4)).prop_map(|(seed, mutations)| BagInput::Bytes { seed, mutations }),
        3 => (any::<Index>(), any::<Index>(), proptest::collection::vec(json::op(), 1..3)).prop_map(|(seed, topic, ops)| BagInput::Spaces { seed, topic, ops }),
        1 => (any::<Index>(), any::<Index>(), any::<Index>(), mutations(3)).prop_map(|(seed, topic, key, mutations)| BagInput::MetaText { seed, topic, key, mutations }),
        3 => (any::<Index>(), any::<Index>(), mutations(3)).prop_map(|(seed, message, mutations)| BagInput::Message { seed, message, mutations }),
        1 => proptest::collection::vec(any::<u8>(), 0..400).prop_map(BagInput::Random),
    ]
}

const TOPICS: [&str; 2] = ["/fame/steps", "/fame/episodes"];
const KEYS: [&str; 2] = [META_SPACES, META_TABLE];

fn bag(input: &BagInput) -> Vec<u8> {
    let s = seeds();
    let seed = |i: &Index| &s[i.index(s.len())].bytes;
    match input {
        BagInput::Bytes { seed: i, mutations } => mutated(seed(i), mutations),
        BagInput::Spaces { seed: i, topic, ops } => {
            let topic = TOPICS[topic.index(2)];
            let mut msgs = messages(seed(i));
            for m in msgs.iter_mut().filter(|m| m.topic == topic) {
                let doc: serde_json::Value = serde_json::from_str(&m.metadata[META_SPACES]).unwrap();
                m.metadata.insert(META_SPACES.into(), json::apply_ops(&doc, ops, false));
            }
            write_bag(&msgs)
        }
        BagInput::MetaText { seed: i, topic, key, mutations } => {
            let (topic, key) = (TOPICS[topic.index(2)], KEYS[key.index(2)]);
            let mut msgs = messages(seed(i));
            for m in msgs.iter_mut().filter(|m| m.topic == topic) {
                let v = String::from_utf8_lossy(&mutated(m.metadata[key].as_bytes(), mutations)).into_owned();
                m.metadata.insert(key.into(), v);
            }
            write_bag(&msgs)
        }
        BagInput::Message { seed: i, message, mutations } => {
            let mut msgs = messages(seed(i));
            let k = message.index(msgs.len());
            msgs[k].data = mutated(&msgs[k].data, mutations);
            write_bag(&msgs)
        }
        BagInput::Random(b) => b.clone(),
    }
}

fn describe(input: &BagInput) -> String {
    let s = seeds();
    let name = |i: &Index| s[i.index(s.len())].name.clone();
    match input {
        BagInput::Bytes { seed, mutations } => format!("`{}`: {}", name(seed), describe_mutations(&s[seed.index(s.len())].bytes, mutations)),
        BagInput::Spaces { seed, topic, .. } | BagInput::MetaText { seed, topic, .. } => {
            let t = TOPICS[topic.index(2)];
            let msgs = messages(&s[seed.index(s.len())].bytes);
            let first = msgs.iter().find(|m| m.topic == t).unwrap();
            let doc: serde_json::Value = serde_json::from_str(&first.metadata[META_SPACES]).unwrap();
            let new = match input {
                BagInput::Spaces { ops, .. } => format!("fame:spaces = {}", json::apply_ops(&doc, ops, false)),
                BagInput::MetaText { key, mutations, .. } => {
                    let key = KEYS[key.index(2)];
                    format!("{key} = {:?}", String::from_utf8_lossy(&mutated(first.metadata[key].as_bytes(), mutations)))
                }
                _ => unreachable!(),
            };
            format!("`{}` rewritten uncompressed with channel {t}: {new}", name(seed))
        }
        BagInput::Message { seed, message, mutations } => {
            let msgs = messages(&s[seed.index(s.len())].bytes);
            let k = message.index(msgs.len());
            format!("`{}` rewritten uncompressed, message {k} ({}): {}", name(seed), msgs[k].topic, describe_mutations(&msgs[k].data, mutations))
        }
        BagInput::Random(b) => format!("random bytes: {b:02x?}"),
    }
}

/// The property runs in a child process (this test binary, run again for this test alone): a reader that
/// aborts (an allocation it cannot have) ends the child, and the parent names the input that was running.
/// With `FAME_FUZZ_KEEP_GOING=1` the parent starts the child again past each abort and lists them all.
#[test]
fn mcap_bag() {
    const CHILD: &str = "FAME_FUZZ_MCAP_CHILD";
    if std::env::var_os(CHILD).is_some() {
        return mcap_bag_property();
    }
    let dir = tempfile::tempdir().unwrap();
    let trace = dir.path().join("trace.txt");
    let findings = dir.path().join("findings.txt");
    let mut skip = 0usize;
    let mut aborts: Vec<(String, String, usize, String)> = Vec::new();
    loop {
        let _ = fs::remove_file(&trace);
        let out = std::process::Command::new(std::env::current_exe().unwrap())
            .args(["--exact", "mcap_bag", "--nocapture", "--test-threads", "1"])
            .env(CHILD, "1")
            .env("FAME_FUZZ_TRACE", &trace)
            .env("FAME_FUZZ_SKIP_CASES", skip.to_string())
            .env("FAME_FUZZ_FINDINGS", &findings)
            .env("RUST_BACKTRACE", "1")
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        if out.status.success() {
            eprint!("{}", stderr.lines().filter(|l| !l.is_empty()).map(|l| format!("{l}\n")).collect::<String>());
            break;
        }
        let last = fs::read_to_string(&trace).unwrap_or_default();
        let case: Option<usize> = last.split("case ").nth(1).and_then(|r| r.split(':').next()).and_then(|n| n.parse().ok());
        let aborted = stderr.lines().chain(stdout.lines()).find(|l| l.contains("memory allocation of"));
        match (aborted, case) {
            (Some(message), Some(n)) => {
                // The frame that asked for the memory: the first one past the allocator's.
                let frame = stderr
                    .lines()
                    .filter_map(|l| l.trim_start().split_once(": ").filter(|(n, _)| n.bytes().all(|b| b.is_ascii_digit())).map(|(_, f)| f.to_string()))
                    .find(|f| !["std::", "core::", "alloc::", "__rustc", "<alloc::"].iter().any(|p| f.starts_with(p)))
                    .unwrap_or_default();
                eprintln!("[fuzz] mcap bag: the process ABORTED at case {n}: {message}\n  in {frame}\n  input: {}", last.trim_end());
                aborts.push((message.to_string(), frame, n, last.trim_end().to_string()));
                if !fuzz_support::keep_going() || aborts.len() >= 50 {
                    break;
                }
                skip = n;
            }
            _ => panic!("the MCAP property's process failed ({}):\n{stdout}\n{stderr}\n  the input running when it ended: {last}", out.status),
        }
    }
    // Panics met by children that aborted later (the last child printed its own).
    let earlier = fs::read_to_string(&findings).unwrap_or_default();
    if !aborts.is_empty() && !earlier.is_empty() {
        eprintln!("[fuzz] mcap bag: panics met on the way (all child runs):\n{earlier}");
    }
    let escaped = earlier.lines().filter(|l| l.contains("] PANIC ")).count();
    assert!(escaped == 0 || !aborts.is_empty(), "panics escaped mcap::read:\n{earlier}");
    if !aborts.is_empty() {
        let mut distinct: Vec<String> = aborts.iter().map(|(_, f, _, _)| f.clone()).collect();
        distinct.sort();
        distinct.dedup();
        let list: Vec<String> = aborts.iter().map(|(m, f, n, i)| format!("  case {n}: {m}\n    in {f}\n    {i}")).collect();
        panic!(
            "mcap::read aborted the process {} times ({} distinct places: {}): a damaged bag must be refused with an error\n{}",
            aborts.len(),
            distinct.len(),
            distinct.join(", "),
            list.join("\n")
        );
    }
}

fn mcap_bag_property() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    for seed in seeds() {
        fs::write(&path, &seed.bytes).unwrap();
        let back = mcap::read(&path).unwrap_or_else(|e| panic!("{}: {e}", seed.name));
        assert!(!back.steps.is_empty() && !back.episodes.is_empty(), "{}", seed.name);
    }
    fuzz_support::run(
        "mcap bag",
        2000,
        bag_input(),
        |input| {
            fs::write(&path, bag(input)).unwrap();
            let Ok(tables) = mcap::read(&path) else { return Ok("read: error") };
            let mut outcome = "decoded";
            for (table, batches) in [(Table::Steps, &tables.steps), (Table::Episodes, &tables.episodes)] {
                for batch in batches.iter() {
                    let Ok(rows) = BatchRows::new(table, batch) else {
                        outcome = "BatchRows: error";
                        continue;
                    };
                    for i in 0..rows.len() {
                        let ok = match table {
                            Table::Steps => rows.get::<StepRow>(i).is_ok(),
                            _ => rows.get::<EpisodeRow>(i).is_ok(),
                        };
                        if !ok {
                            outcome = "row: error";
                        }
                        std::hint::black_box(rows.fields(i));
                    }
                }
            }
            Ok(outcome)
        },
        describe,
    );
}
