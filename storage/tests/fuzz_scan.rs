//! Bounded fuzzing of the polars reader of a table (`reader::scan`, collected by `reader::collect`): whatever bytes a part holds,
//! scanning and collecting it answers `Ok` or a typed error, never a panic. The inputs are those of the part
//! properties of `fuzz_readers.rs` (mutated valid parts of every table, crossovers, random bytes); a separate
//! test binary because polars decodes on its own worker threads, whose panics this one reports apart.

mod common;
mod fuzz_parts;
mod fuzz_support;

use proptest::prelude::*;
use proptest::sample::Index;

use fame_storage::{reader, Table};
use fuzz_parts::*;
use fuzz_support::replace_file;

#[test]
fn scan_part() {
    let scratches: Vec<Scratch> = Table::ALL.iter().map(|&t| scratch(t)).collect();
    let pick = |k: &Index| k.index(4);
    for (k, s) in scratches.iter().enumerate() {
        for seed in part_seeds(Table::ALL[k]) {
            replace_file(&s.part, &seed.bytes);
            let df = reader::scan(&s.run, Table::ALL[k]).and_then(|f| reader::collect(&s.run, Table::ALL[k], f));
            assert!(df.is_ok(), "{}", seed.name);
        }
    }
    fuzz_support::run(
        "scan part (polars)",
        5000,
        (any::<Index>(), part_input()),
        |(k, input)| {
            let table = Table::ALL[pick(k)];
            let s = &scratches[pick(k)];
            let (bytes, _) = part_bytes(part_seeds(table), input);
            replace_file(&s.part, &bytes);
            let Ok(frame) = reader::scan(&s.run, table) else { return Ok("scan: error") };
            Ok(match reader::collect(&s.run, table, frame) {
                Ok(df) => {
                    std::hint::black_box(df.height());
                    "collected"
                }
                Err(_) => "collect: error",
            })
        },
        |(k, input)| format!("{} table: {}", Table::ALL[pick(k)].name(), describe_part(part_seeds(Table::ALL[pick(k)]), input)),
    );
}
