//! Bounded fuzzing of `RunConfig::parse`: whatever text a config file holds, parsing answers `Ok` or a typed
//! error, never a panic. The inputs are the repository's configs (`configs/*.toml`, `tests/fixtures/*.toml`)
//! mutated bytewise, line by line and value by value (numbers such as 1e308, -1, nan, inf, 2^63, huge
//! integers, empty strings, wrong types), with their task ids rewritten, and random TOML documents and text.
//!
//! Configs that parse but hold values no run can mean (NaN or negative rates, probabilities above 1, step
//! counts beyond 10^12, ...) are listed at the end as notes; `FAME_FUZZ_STRICT_CONFIG=1` makes a step count
//! above 10^12 a failure. `storage/tests/fuzz_support` documents the other knobs.

#[path = "../../storage/tests/fuzz_support/mod.rs"]
mod fuzz_support;

use std::path::PathBuf;
use std::sync::OnceLock;

use proptest::prelude::*;
use proptest::sample::Index;

use fame_pipeline::config::RunConfig;
use fuzz_support::{describe_mutations, mutated, mutations, LineOp, Mutation};

const TARGET: &str = "RunConfig::parse";

// ---------------------------------------------------------------------------------------------------------
// Seeds.

struct Seed {
    name: String,
    text: String,
}

fn seeds() -> &'static [Seed] {
    static SEEDS: OnceLock<Vec<Seed>> = OnceLock::new();
    SEEDS.get_or_init(|| {
        let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into())).join("..");
        let mut out = Vec::new();
        for dir in ["configs", "tests/fixtures"] {
            let mut paths: Vec<PathBuf> = std::fs::read_dir(root.join(dir))
                .unwrap_or_else(|e| panic!("{dir}: {e}"))
                .map(|e| e.unwrap().path())
                .filter(|p| p.extension().is_some_and(|e| e == "toml"))
                .collect();
            paths.sort();
            for p in paths {
                out.push(Seed { name: format!("{dir}/{}", p.file_name().unwrap().to_string_lossy()), text: std::fs::read_to_string(&p).unwrap() });
            }
        }
        for (name, text) in [
            ("minimal", "sequence = \"minatar-1\"\n"),
            ("minimal-ppo", "method = \"reset\"\nsequence = [\"gym/CartPole-v1\"]\nsteps_per_task = 4096\n[learner]\nalgo = \"ppo\"\npreset = \"cartpole\"\n"),
            ("minimal-sac", "sequence = [\"metaworld/reach\"]\nsteps_per_task = 10000\n[learner]\nalgo = \"sac\"\n"),
        ] {
            out.push(Seed { name: name.into(), text: text.into() });
        }
        out
    })
}

// ---------------------------------------------------------------------------------------------------------
// Values, keys and ids.

/// Every field of the config, by table (`""` is the top level).
const FIELDS: &[(&str, &[&str])] = &[
    ("", &["name", "seed", "method", "sequence", "tasks", "steps_per_task"]),
    (
        "learner",
        &[
            "algo", "preset", "lr", "batch_size", "replay_capacity", "learning_starts", "update_every", "target_update_every", "gamma",
            "epsilon", "hidden", "reward_scale", "n_envs",
        ],
    ),
    ("warmup", &["steps", "episode_cap", "rule", "alpha", "bc_steps", "lambda", "tau", "sample"]),
    (
        "meta",
        &["last_n", "capacity", "capacity_policy", "divergence", "actions", "tau", "epochs", "batch_size", "batches_per_epoch", "lr", "lr_decay", "decay_every"],
    ),
    ("eval", &["episodes", "episode_cap", "epsilon", "sample"]),
];

/// Literal TOML values: the numbers that break ranges and widths, and wrong types.
const LITERALS: &[&str] = &[
    "1e308", "-1e308", "1e-308", "5e-324", "-1", "0", "1", "2", "-0.0", "0.0", "0.5", "1.5", "nan", "+nan", "-nan", "inf", "+inf", "-inf",
    "9223372036854775807", "-9223372036854775808", "9223372036854775808", "18446744073709551615", "6148914691236517206",
    "3074457345618258603", "1000000000001", "1e12", "1e13", "4294967295", "4294967296", "2147483648", "65535", "65536", "0x7fffffffffffffff",
    "0o777", "0b1", "1_000_000_000_000", "100000000000000000000", "\"\"", "\" \"", "\"nan\"", "\"x\"", "true", "false", "[]", "[1]",
    "[\"\"]", "{}", "1979-05-27T07:32:00Z", "'''multi'''",
];

/// Words the string fields take (and near misses).
const WORDS: &[&str] = &[
    "fame", "reset", "finetune", "largebuffer", "multihead", "average", "dqn", "sac", "ppo", "paper", "paper-meta-lr", "minatar", "cartpole",
    "ranking", "welch", "t-test", "bootstrap", "kl", "q-l2", "ql2", "q-l2-all", "wd", "balanced", "fifo", "behaviour", "greedy", "minatar-1",
    "minatar-10", "metaworld-1", "cw10", "ale-freeway", "ale-spaceinvaders", "FAME", "Dqn", "",
];

/// Task ids and near misses (options out of range, repeated, malformed, unknown families).
const IDS: &[&str] = &[
    "minatar/breakout", "minatar/breakout?obs=shared7", "minatar/seaquest?obs=shared7", "minatar/breakout?sticky=1e999", "minatar/breakout?sticky=nan",
    "minatar/breakout?sticky=-0", "minatar/breakout?max_steps=0", "minatar/breakout?max_steps=18446744073709551615",
    "minatar/breakout?max_steps=18446744073709551616", "minatar/breakout?max_steps=1&max_steps=2", "minatar/breakout?ramping=1",
    "minatar/breakout?&&", "minatar/breakout?=", "minatar/breakout?sticky", "minatar/", "minatar/é", "metaworld/reach",
    "metaworld/reach-v2", "metaworld/reach-v9", "metaworld/reach?goal_seed=18446744073709551615", "metaworld/reach?goal_seed=4294967296",
    "metaworld/reach?goal_seed=-1", "metaworld/reach?max_steps=501", "metaworld/reach?goal_seed=1&goal_seed=2", "ale/Freeway?mode=-1",
    "ale/Freeway?mode=99999999999999999999", "ale/Freeway?difficulty=2147483648", "ale/Freeway?skip=0", "ale/Freeway?noop_max=-1",
    "ale/freeway", "ale/", "ale/Free way", "gym/CartPole-v1", "gym/CartPole-v1?x=nan", "gym/CartPole-v1?=1", "gym/", "gym", "", " ", "/",
    "?", "minatar/breakout ", " minatar/breakout", "MINATAR/breakout",
];

#[derive(Clone, Debug)]
enum Val {
    Lit(&'static str),
    Word(&'static str),
    Int(i64),
    Float(f64),
    Str(String),
}

fn toml_float(f: f64) -> String {
    if f.is_nan() {
        "nan".into()
    } else if f.is_infinite() {
        if f > 0.0 { "inf".into() } else { "-inf".into() }
    } else {
        let s = format!("{f:?}");
        if s.contains('.') || s.contains('e') { s } else { format!("{s}.0") }
    }
}

impl Val {
    fn text(&self) -> String {
        match self {
            Val::Lit(s) => s.to_string(),
            Val::Word(w) => format!("\"{w}\""),
            Val::Int(i) => i.to_string(),
            Val::Float(f) => toml_float(*f),
            Val::Str(s) => serde_json::to_string(s).unwrap(),
        }
    }
}

fn val() -> impl Strategy<Value = Val> {
    prop_oneof![
        5 => proptest::sample::select(LITERALS).prop_map(Val::Lit),
        3 => proptest::sample::select(WORDS).prop_map(Val::Word),
        2 => prop_oneof![any::<i64>(), -10i64..10_000, Just(i64::MAX), Just(i64::MIN)].prop_map(Val::Int),
        2 => prop_oneof![any::<f64>(), -2.0f64..2.0, Just(f64::MAX), Just(f64::MIN_POSITIVE)].prop_map(Val::Float),
        1 => "\\PC{0,12}".prop_map(Val::Str),
    ]
}

#[derive(Clone, Debug)]
enum Id {
    Known(&'static str),
    Built { family: &'static str, name: String, query: Vec<(String, String)> },
    Random(String),
}

fn id() -> impl Strategy<Value = Id> {
    let option = (
        prop_oneof![
            proptest::sample::select(vec!["sticky", "ramping", "actions", "obs", "max_steps", "goal_seed", "mode", "difficulty", "skip", "frameskip", "noop_max", "clip_rewards", "full_action_space", ""]).prop_map(String::from),
            "[a-z_]{1,6}",
        ],
        prop_oneof![proptest::sample::select(LITERALS).prop_map(|s| s.trim_matches('"').to_string()), "[ -~]{0,6}"],
    );
    prop_oneof![
        4 => proptest::sample::select(IDS).prop_map(Id::Known),
        3 => (
            proptest::sample::select(vec!["minatar", "metaworld", "ale", "gym", "x"]),
            prop_oneof![proptest::sample::select(vec!["breakout", "asterix", "seaquest", "reach", "door-close", "Freeway", "CartPole-v1", ""]).prop_map(String::from), "\\PC{0,8}"],
            proptest::collection::vec(option, 0..3),
        )
            .prop_map(|(family, name, query)| Id::Built { family, name, query }),
        1 => "\\PC{0,16}".prop_map(Id::Random),
    ]
}

impl Id {
    fn text(&self) -> String {
        match self {
            Id::Known(s) => s.to_string(),
            Id::Built { family, name, query } => {
                let q: Vec<String> = query.iter().map(|(k, v)| format!("{k}={v}")).collect();
                if q.is_empty() { format!("{family}/{name}") } else { format!("{family}/{name}?{}", q.join("&")) }
            }
            Id::Random(s) => s.clone(),
        }
    }
}

// ---------------------------------------------------------------------------------------------------------
// Mutations of a config's text.

#[derive(Clone, Debug)]
struct Set {
    table: Index,
    key: Index,
    value: Val,
}

#[derive(Clone, Debug)]
enum Input {
    Bytes { seed: Index, mutations: Vec<Mutation> },
    /// Fields set (replaced where the config has them, added where not).
    Set { seed: Index, sets: Vec<Set> },
    /// The value of one of the config's own `key = value` lines replaced.
    Replace { seed: Index, line: Index, value: Val },
    Lines { seed: Index, ops: Vec<LineOp> },
    /// The sequence replaced by a list of ids (or one name).
    Sequence { seed: Index, ids: Vec<Id>, named: bool },
    RandomToml(Doc),
    RandomText(String),
}

fn input() -> impl Strategy<Value = Input> {
    let set = (any::<Index>(), any::<Index>(), val()).prop_map(|(table, key, value)| Set { table, key, value });
    prop_oneof![
        3 => (any::<Index>(), mutations(4)).prop_map(|(seed, mutations)| Input::Bytes { seed, mutations }),
        6 => (any::<Index>(), proptest::collection::vec(set, 1..5)).prop_map(|(seed, sets)| Input::Set { seed, sets }),
        4 => (any::<Index>(), any::<Index>(), val()).prop_map(|(seed, line, value)| Input::Replace { seed, line, value }),
        1 => (any::<Index>(), proptest::collection::vec(fuzz_support::line_op(), 1..3)).prop_map(|(seed, ops)| Input::Lines { seed, ops }),
        2 => (any::<Index>(), proptest::collection::vec(id(), 0..4), proptest::bool::weighted(0.1)).prop_map(|(seed, ids, named)| Input::Sequence { seed, ids, named }),
        2 => doc().prop_map(Input::RandomToml),
        1 => prop_oneof!["\\PC{0,300}", proptest::collection::vec(any::<u8>(), 0..300).prop_map(|b| String::from_utf8_lossy(&b).into_owned())].prop_map(Input::RandomText),
    ]
}

/// The line range of a table (`""`: the top level) and the index of its header line, if it has one.
fn table_range(lines: &[String], table: &str) -> Option<(Option<usize>, usize, usize)> {
    let header = |l: &str| {
        let t = l.trim();
        (t.starts_with('[') && !t.starts_with("[[")).then(|| t.trim_start_matches('[').split(']').next().unwrap_or("").trim().to_string())
    };
    let starts: Vec<(usize, String)> = lines.iter().enumerate().filter_map(|(i, l)| header(l).map(|h| (i, h))).collect();
    if table.is_empty() {
        return Some((None, 0, starts.first().map_or(lines.len(), |s| s.0)));
    }
    let k = starts.iter().position(|(_, h)| h == table)?;
    let end = starts.get(k + 1).map_or(lines.len(), |s| s.0);
    Some((Some(starts[k].0), starts[k].0 + 1, end))
}

fn key_of(line: &str) -> Option<&str> {
    let (k, _) = line.split_once('=')?;
    let k = k.trim();
    (!k.is_empty() && k.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')).then_some(k)
}

fn set_field(text: &str, table: &str, key: &str, value: &str) -> String {
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let line = format!("{key} = {value}");
    match table_range(&lines, table) {
        Some((_, start, end)) => match (start..end).find(|&i| key_of(&lines[i]) == Some(key)) {
            Some(i) => lines[i] = line,
            None => lines.insert(start, line),
        },
        None => {
            lines.push(format!("[{table}]"));
            lines.push(line);
        }
    }
    lines.join("\n") + "\n"
}

fn config_text(input: &Input) -> String {
    let seeds = seeds();
    let seed = |i: &Index| &seeds[i.index(seeds.len())].text;
    match input {
        Input::Bytes { seed: s, mutations } => String::from_utf8_lossy(&mutated(seed(s).as_bytes(), mutations)).into_owned(),
        Input::Set { seed: s, sets } => {
            let mut t = seed(s).clone();
            for set in sets {
                let (table, keys) = FIELDS[set.table.index(FIELDS.len())];
                t = set_field(&t, table, keys[set.key.index(keys.len())], &set.value.text());
            }
            t
        }
        Input::Replace { seed: s, line, value } => {
            let mut lines: Vec<String> = seed(s).lines().map(String::from).collect();
            let assignments: Vec<usize> = (0..lines.len()).filter(|&i| key_of(&lines[i]).is_some()).collect();
            if !assignments.is_empty() {
                let i = assignments[line.index(assignments.len())];
                let key = key_of(&lines[i]).unwrap().to_string();
                lines[i] = format!("{key} = {}", value.text());
            }
            lines.join("\n") + "\n"
        }
        Input::Lines { seed: s, ops } => ops.iter().fold(seed(s).clone(), |t, op| fuzz_support::apply_line_op(&t, op)),
        Input::Sequence { seed: s, ids, named } => {
            let value = if *named {
                serde_json::to_string(&ids.first().map(Id::text).unwrap_or_default()).unwrap()
            } else {
                let items: Vec<String> = ids.iter().map(|i| serde_json::to_string(&i.text()).unwrap()).collect();
                format!("[{}]", items.join(", "))
            };
            // Multi-line sequences: the first line is replaced, the rest removed.
            let mut lines: Vec<String> = seed(s).lines().map(String::from).collect();
            if let Some(i) = lines.iter().position(|l| key_of(l) == Some("sequence")) {
                let mut end = i;
                if lines[i].contains('[') && !lines[i].contains(']') {
                    while end + 1 < lines.len() && !lines[end].contains(']') {
                        end += 1;
                    }
                }
                lines.drain(i + 1..=end);
                lines[i] = format!("sequence = {value}");
            }
            lines.join("\n") + "\n"
        }
        Input::RandomToml(d) => d.text(),
        Input::RandomText(t) => t.clone(),
    }
}

fn describe(input: &Input) -> String {
    let seeds = seeds();
    let name = |i: &Index| seeds[i.index(seeds.len())].name.clone();
    let how = match input {
        Input::Bytes { seed, mutations } => format!("`{}` with {}", name(seed), describe_mutations(seeds[seed.index(seeds.len())].text.as_bytes(), mutations)),
        Input::Set { seed, sets } => {
            let s: Vec<String> = sets
                .iter()
                .map(|s| {
                    let (table, keys) = FIELDS[s.table.index(FIELDS.len())];
                    format!("{}{} = {}", if table.is_empty() { String::new() } else { format!("{table}.") }, keys[s.key.index(keys.len())], s.value.text())
                })
                .collect();
            format!("`{}` with {}", name(seed), s.join(", "))
        }
        Input::Replace { seed, .. } | Input::Lines { seed, .. } | Input::Sequence { seed, .. } => format!("`{}` edited ({input:?})", name(seed)),
        Input::RandomToml(_) => "a random TOML document".into(),
        Input::RandomText(_) => "random text".into(),
    };
    let text = config_text(input);
    let text = if text.len() > 1500 { format!("{}...", &text[..text.floor_char_boundary(1500)]) } else { text };
    format!("{how}\n    text: {text:?}")
}

// ---------------------------------------------------------------------------------------------------------
// Random TOML documents.

#[derive(Clone, Debug)]
enum TVal {
    Int(i64),
    Float(f64),
    Bool(bool),
    Str(String),
    Lit(&'static str),
    Array(Vec<TVal>),
    Inline(Vec<(String, TVal)>),
}

impl TVal {
    fn text(&self) -> String {
        match self {
            TVal::Int(i) => i.to_string(),
            TVal::Float(f) => toml_float(*f),
            TVal::Bool(b) => b.to_string(),
            TVal::Str(s) => serde_json::to_string(s).unwrap(),
            TVal::Lit(l) => l.to_string(),
            TVal::Array(a) => format!("[{}]", a.iter().map(TVal::text).collect::<Vec<_>>().join(", ")),
            TVal::Inline(kv) => format!("{{ {} }}", kv.iter().map(|(k, v)| format!("{k} = {}", v.text())).collect::<Vec<_>>().join(", ")),
        }
    }
}

fn any_key() -> impl Strategy<Value = String> {
    let known: Vec<&'static str> = FIELDS.iter().flat_map(|(_, keys)| keys.iter().copied()).collect();
    prop_oneof![4 => proptest::sample::select(known).prop_map(String::from), 1 => "[a-z_]{1,10}"]
}

fn tval() -> impl Strategy<Value = TVal> {
    let leaf = prop_oneof![
        any::<i64>().prop_map(TVal::Int),
        (0i64..100_000).prop_map(TVal::Int),
        any::<f64>().prop_map(TVal::Float),
        any::<bool>().prop_map(TVal::Bool),
        proptest::sample::select(WORDS).prop_map(|w| TVal::Str(w.to_string())),
        proptest::sample::select(IDS).prop_map(|w| TVal::Str(w.to_string())),
        proptest::sample::select(LITERALS).prop_map(TVal::Lit),
        "\\PC{0,10}".prop_map(TVal::Str),
    ];
    leaf.prop_recursive(3, 24, 4, |inner| {
        prop_oneof![
            proptest::collection::vec(inner.clone(), 0..4).prop_map(TVal::Array),
            proptest::collection::vec((any_key(), inner), 0..3).prop_map(TVal::Inline),
        ]
    })
}

#[derive(Clone, Debug)]
struct Doc {
    top: Vec<(String, TVal)>,
    tables: Vec<(String, Vec<(String, TVal)>)>,
}

fn doc() -> impl Strategy<Value = Doc> {
    let table_name = prop_oneof![4 => proptest::sample::select(vec!["learner", "warmup", "meta", "eval"]).prop_map(String::from), 1 => "[a-z]{1,6}"];
    let pairs = || proptest::collection::vec((any_key(), tval()), 0..6);
    (pairs(), proptest::collection::vec((table_name, pairs()), 0..4)).prop_map(|(top, tables)| Doc { top, tables })
}

impl Doc {
    fn text(&self) -> String {
        let mut out = String::new();
        for (k, v) in &self.top {
            out.push_str(&format!("{k} = {}\n", v.text()));
        }
        for (name, pairs) in &self.tables {
            out.push_str(&format!("[{name}]\n"));
            for (k, v) in pairs {
                out.push_str(&format!("{k} = {}\n", v.text()));
            }
        }
        out
    }
}

// ---------------------------------------------------------------------------------------------------------
// What an accepted config should not hold.

/// The values of an accepted config that no run can mean, as (what, value).
fn absurd(c: &RunConfig) -> Vec<(&'static str, String)> {
    const HUGE: u64 = 1_000_000_000_000;
    let mut out: Vec<(&'static str, String)> = Vec::new();
    let mut flag = |cond: bool, what: &'static str, v: String| {
        if cond {
            out.push((what, v));
        }
    };
    let unit = |v: f64| (0.0..=1.0).contains(&v);
    let positive = |v: f64| v.is_finite() && v > 0.0;
    flag(c.steps_per_task > HUGE, "steps_per_task > 1e12", c.steps_per_task.to_string());
    flag(c.warmup.steps > HUGE, "warmup.steps > 1e12", c.warmup.steps.to_string());
    flag(c.warmup.steps.checked_mul(3).is_none(), "3 * warmup.steps overflows u64", c.warmup.steps.to_string());
    flag(c.warmup.bc_steps > HUGE, "warmup.bc_steps > 1e12", c.warmup.bc_steps.to_string());
    flag(!(c.warmup.alpha > 0.0 && c.warmup.alpha < 1.0), "warmup.alpha outside (0, 1) or NaN", c.warmup.alpha.to_string());
    flag(!(c.warmup.lambda.is_finite() && c.warmup.lambda >= 0.0), "warmup.lambda negative, NaN or infinite", c.warmup.lambda.to_string());
    flag(!positive(c.warmup.tau as f64), "warmup.tau not a positive finite number", c.warmup.tau.to_string());
    flag(c.warmup.episode_cap == 0, "warmup.episode_cap = 0", "0".into());
    let l = &c.learner;
    if let Some(v) = l.lr {
        flag(!positive(v), "learner.lr not a positive finite number", v.to_string());
        flag(v > 1.0, "learner.lr > 1", v.to_string());
    }
    if let Some(v) = l.gamma {
        flag(!unit(v as f64), "learner.gamma outside [0, 1] or NaN", v.to_string());
    }
    if let Some(v) = l.epsilon {
        flag(!unit(v), "learner.epsilon outside [0, 1] or NaN", v.to_string());
    }
    if let Some(v) = l.reward_scale {
        flag(!(1e-6..=1e6).contains(&v), "learner.reward_scale beyond 1e-6..1e6", v.to_string());
    }
    if let Some(v) = l.batch_size {
        flag(v > 10_000_000, "learner.batch_size > 1e7", v.to_string());
    }
    if let Some(v) = l.replay_capacity {
        flag(v > 1_000_000_000, "learner.replay_capacity > 1e9 (allocated up front?)", v.to_string());
    }
    if let Some(v) = l.learning_starts {
        flag(v as u64 > c.steps_per_task, "learner.learning_starts > steps_per_task (never learns)", format!("{v} > {}", c.steps_per_task));
    }
    if let Some(v) = l.update_every {
        flag(v > c.steps_per_task, "learner.update_every > steps_per_task (never updates)", format!("{v} > {}", c.steps_per_task));
    }
    if let Some(v) = l.target_update_every {
        flag(v > HUGE, "learner.target_update_every > 1e12", v.to_string());
    }
    if let Some(v) = l.hidden {
        flag(v > 100_000, "learner.hidden > 1e5", v.to_string());
    }
    if let Some(v) = l.n_envs {
        flag(v > 10_000, "learner.n_envs > 1e4", v.to_string());
    }
    let m = &c.meta;
    flag(!positive(m.tau as f64), "meta.tau not a positive finite number", m.tau.to_string());
    flag(m.lr > 1.0, "meta.lr > 1", m.lr.to_string());
    flag(!(m.lr_decay > 0.0 && m.lr_decay <= 1.0), "meta.lr_decay outside (0, 1] or NaN", m.lr_decay.to_string());
    flag(m.capacity > 1_000_000_000, "meta.capacity > 1e9", m.capacity.to_string());
    flag(m.last_n > HUGE, "meta.last_n > 1e12", m.last_n.to_string());
    flag(m.epochs > 1_000_000, "meta.epochs > 1e6", m.epochs.to_string());
    flag(m.batch_size > 10_000_000, "meta.batch_size > 1e7", m.batch_size.to_string());
    flag(m.batches_per_epoch.is_some_and(|b| b > 1_000_000_000), "meta.batches_per_epoch > 1e9", format!("{:?}", m.batches_per_epoch));
    flag(m.decay_every > 1_000_000_000, "meta.decay_every > 1e9", m.decay_every.to_string());
    flag(!unit(c.eval.epsilon), "eval.epsilon outside [0, 1] or NaN", c.eval.epsilon.to_string());
    flag(c.eval.episodes > 1_000_000, "eval.episodes > 1e6", c.eval.episodes.to_string());
    flag(c.eval.episode_cap > 100_000_000, "eval.episode_cap > 1e8", c.eval.episode_cap.to_string());
    flag(c.tasks.is_some_and(|t| t > 10_000), "tasks > 1e4", format!("{:?}", c.tasks));
    flag(c.name.as_deref().is_some_and(|n| n.trim().is_empty() || n.contains('/') || n.contains('\0')), "name empty or with '/' or NUL", format!("{:?}", c.name));
    out
}

fn strict() -> bool {
    std::env::var("FAME_FUZZ_STRICT_CONFIG").is_ok_and(|v| !v.is_empty() && v != "0")
}

/// Parses `text`; an accepted config's absurd values become notes (or, strictly, a failure for step counts).
fn check(text: &str, describe: impl Fn() -> String) -> Result<&'static str, String> {
    match RunConfig::parse(text, "fuzz.toml") {
        Err(e) => {
            let msg = e.to_string();
            if !msg.contains("fuzz.toml") {
                fuzz_support::note(TARGET, "an error that does not name the file", || format!("{msg}\n    from: {}", describe()));
            }
            Ok("refused")
        }
        Ok(cfg) => {
            let bad = absurd(&cfg);
            for (what, value) in &bad {
                fuzz_support::note(TARGET, format!("ACCEPTED {what}"), || format!("value {value}; {}", describe()));
                if strict() && what.starts_with("steps_per_task") || strict() && what.starts_with("warmup.steps") {
                    return Err(format!("accepted {what} ({value})"));
                }
            }
            // What a run does next with an accepted config: its ids, its learner, its divergence.
            let _ = std::hint::black_box(cfg.task_ids());
            if let Ok(kind) = cfg.learner.kind() {
                let _ = std::hint::black_box(cfg.meta.divergence_for(&kind));
            }
            let _ = std::hint::black_box(cfg.warmup.rule(cfg.seed));
            let _ = std::hint::black_box(cfg.meta.integrate(cfg.seed));
            let _ = std::hint::black_box(serde_json::to_value(&cfg));
            Ok(if bad.is_empty() { "accepted" } else { "accepted with absurd values" })
        }
    }
}

#[test]
fn parse_mutated_and_random_configs() {
    let seeds = seeds();
    let ok = seeds.iter().filter(|s| RunConfig::parse(&s.text, &s.name).is_ok()).count();
    eprintln!("[fuzz] {TARGET}: {} seeds, {ok} of them valid", seeds.len());
    assert!(ok > 0, "no seed config parses");
    fuzz_support::run(TARGET, 20_000, input(), |i| check(&config_text(i), || describe(i)), describe);
}

/// A fixed list of out-of-range values, each set on a small valid config: which ones `parse` accepts today
/// (printed; not asserted until the range checks land, see `FAME_FUZZ_STRICT_CONFIG`).
#[test]
fn absurd_values_accepted_today() {
    let base = "sequence = [\"minatar/breakout\"]\nsteps_per_task = 100000\n";
    let cases: &[(&str, &str)] = &[
        ("steps_per_task = 2^63-1", "sequence = [\"minatar/breakout\"]\nsteps_per_task = 9223372036854775807\n"),
        ("steps_per_task = 1e12 + 1", "sequence = [\"minatar/breakout\"]\nsteps_per_task = 1000000000001\n"),
        ("warmup.steps = 2^63-1 (steps_per_task too)", "sequence = [\"minatar/breakout\"]\nsteps_per_task = 9223372036854775807\n[warmup]\nsteps = 9223372036854775806\n"),
        ("warmup.steps = 6148914691236517206 (3x wraps to 2)", "sequence = [\"minatar/breakout\"]\nsteps_per_task = 10\n[warmup]\nsteps = 6148914691236517206\n"),
        ("warmup.steps = 1e12 + 1, method reset", "method = \"reset\"\nsequence = [\"minatar/breakout\"]\nsteps_per_task = 100\n[warmup]\nsteps = 1000000000001\n"),
        ("warmup.bc_steps = 2^63-1", "[warmup]\nbc_steps = 9223372036854775807\n"),
        ("learner.lr = nan", "[learner]\nlr = nan\n"),
        ("learner.lr = -1", "[learner]\nlr = -1.0\n"),
        ("learner.lr = inf", "[learner]\nlr = inf\n"),
        ("learner.lr = 1e308", "[learner]\nlr = 1e308\n"),
        ("learner.lr = 0 (ppo)", "[learner]\nlr = 0.0\n"),
        ("learner.gamma = 1.5", "[learner]\ngamma = 1.5\n"),
        ("learner.gamma = nan", "[learner]\ngamma = nan\n"),
        ("learner.epsilon = 2", "[learner]\nepsilon = 2.0\n"),
        ("learner.epsilon = -0.5", "[learner]\nepsilon = -0.5\n"),
        ("learner.epsilon = nan", "[learner]\nepsilon = nan\n"),
        ("learner.batch_size = 2^63-1", "[learner]\nbatch_size = 9223372036854775807\nreplay_capacity = 9223372036854775807\n"),
        ("learner.replay_capacity = 2^63-1", "[learner]\nreplay_capacity = 9223372036854775807\n"),
        ("learner.learning_starts = 2^63-1", "[learner]\nlearning_starts = 9223372036854775807\n"),
        ("learner.update_every = 2^63-1", "[learner]\nupdate_every = 9223372036854775807\n"),
        ("learner.reward_scale = 1e-300 (dqn)", "[learner]\nreward_scale = 1e-300\n"),
        ("learner.reward_scale = 1e300 (dqn)", "[learner]\nreward_scale = 1e300\n"),
        ("warmup.alpha = nan (welch)", "[warmup]\nrule = \"welch\"\nalpha = nan\n"),
        ("warmup.alpha = 5 (bootstrap)", "[warmup]\nrule = \"bootstrap\"\nalpha = 5.0\n"),
        ("warmup.alpha = -1 (ranking)", "[warmup]\nalpha = -1.0\n"),
        ("warmup.lambda = -1", "[warmup]\nlambda = -1.0\n"),
        ("warmup.lambda = inf", "[warmup]\nlambda = inf\n"),
        ("warmup.tau = 0", "[warmup]\ntau = 0.0\n"),
        ("warmup.tau = nan", "[warmup]\ntau = nan\n"),
        ("warmup.episode_cap = 0", "[warmup]\nepisode_cap = 0\n"),
        ("meta.tau = -1", "[meta]\ntau = -1.0\n"),
        ("meta.tau = nan", "[meta]\ntau = nan\n"),
        ("meta.lr = 1e308", "[meta]\nlr = 1e308\n"),
        ("meta.lr_decay = nan", "[meta]\nlr_decay = nan\n"),
        ("meta.lr_decay = -1", "[meta]\nlr_decay = -1.0\n"),
        ("meta.lr_decay = 2", "[meta]\nlr_decay = 2.0\n"),
        ("meta.capacity = 2^63-1", "[meta]\ncapacity = 9223372036854775807\n"),
        ("meta.last_n = 2^63-1", "[meta]\nlast_n = 9223372036854775807\n"),
        ("meta.epochs = 2^63-1", "[meta]\nepochs = 9223372036854775807\n"),
        ("meta.batch_size = 2^63-1", "[meta]\nbatch_size = 9223372036854775807\n"),
        ("meta.batches_per_epoch = 2^63-1", "[meta]\nbatches_per_epoch = 9223372036854775807\n"),
        ("meta.decay_every = 2^63-1", "[meta]\ndecay_every = 9223372036854775807\n"),
        ("eval.epsilon = 1.5", "[eval]\nepsilon = 1.5\n"),
        ("eval.epsilon = nan", "[eval]\nepsilon = nan\n"),
        ("eval.episodes = 4294967295", "[eval]\nepisodes = 4294967295\n"),
        ("eval.episode_cap = 4294967295", "[eval]\nepisode_cap = 4294967295\n"),
        ("name = \"\"", "name = \"\"\n"),
        ("name = \"../../x\"", "name = \"../../x\"\n"),
        ("seed = -1", "seed = -1\n"),
        ("tasks = 0", "tasks = 0\n"),
    ];
    let sac = "sequence = [\"metaworld/reach\"]\nsteps_per_task = 100000\n[learner]\nalgo = \"sac\"\n";
    let ppo = "method = \"reset\"\nsequence = [\"gym/CartPole-v1\"]\nsteps_per_task = 4096\n[learner]\nalgo = \"ppo\"\npreset = \"cartpole\"\n";
    let extra: &[(&str, String)] = &[
        ("sac learner.lr = nan", format!("{sac}lr = nan\n")),
        ("sac learner.gamma = -1", format!("{sac}gamma = -1.0\n")),
        ("sac learner.hidden = 2^63-1", format!("{sac}hidden = 9223372036854775807\n")),
        ("ppo learner.lr = inf", format!("{ppo}lr = inf\n")),
        ("ppo learner.n_envs = 2^62 (n_envs x n_steps wraps)", format!("{ppo}n_envs = 4611686018427387904\n")),
        ("ppo learner.hidden = 2^63-1", format!("{ppo}hidden = 9223372036854775807\n")),
    ];
    let mut accepted = Vec::new();
    let mut lines = Vec::new();
    let all = cases
        .iter()
        .map(|(what, toml)| {
            // Cases that set the sequence stand alone; the others extend the base config (a table header
            // after the base's top-level keys).
            (what.to_string(), if toml.starts_with("sequence") || toml.starts_with("method") { toml.to_string() } else if toml.starts_with('[') { format!("{base}{toml}") } else { format!("{toml}{base}") })
        })
        .chain(extra.iter().map(|(w, t)| (w.to_string(), t.clone())));
    for (what, toml) in all {
        let caught = fuzz_support::catch(|| RunConfig::parse(&toml, "fixed.toml").map(|_| ()).map_err(|e| e.to_string()));
        let verdict = match caught.value {
            Ok(Ok(())) => {
                accepted.push(what.clone());
                "ACCEPTED".to_string()
            }
            Ok(Err(e)) => format!("refused: {}", e.lines().next().unwrap_or("")),
            Err(p) => format!("PANIC at {}: {}", p.location, p.message),
        };
        lines.push(format!("  {what:<55} {verdict}"));
    }
    eprintln!("[fuzz] {TARGET}: fixed out-of-range values ({} accepted of {}):\n{}", accepted.len(), lines.len(), lines.join("\n"));
    assert!(lines.iter().all(|l| !l.contains("PANIC")), "RunConfig::parse panicked:\n{}", lines.join("\n"));
}
