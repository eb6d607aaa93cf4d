//! The continual-learning methods `fame run --method` knows, one file each: how a task starts (which
//! weights, which replay, BC or not), how its fast checkpoint is stored, what happens at its end, and which
//! policies are evaluated and exported after it. Each implements the task driver's interface,
//! [`crate::continual::task::ContinualMethod`].
//!
//! [`METHODS`] is the one table of them: a row names a method, the learners it runs with, its own config
//! section, the line `fame run --help` says of it, and its implementation. Configs and manifests name a
//! method by its row's name ([`crate::config::MethodName`]), checked against the table with the config
//! ([`check`]); [`of`] finds a name's row.
//!
//! Adding a method: a file here implementing `ContinualMethod`, and its row in [`METHODS`]. A method
//! with settings of its own also adds its section to `config::RunConfig` (an optional field named as the
//! row's `section`, resolved by its `resolve`, cleared by `clear_method_sections`).

mod average;
mod componet;
mod fame;
mod finetune;
mod largebuffer;
pub(crate) mod multihead;
mod packnet;
mod progressivenet;
mod ptdqn;
mod reset;

use fame_trainers::Algo;

use crate::config::RunConfig;
use crate::continual::task::{ContinualMethod, Plan};

/// A method as every part of fame sees it: one row of [`METHODS`].
pub struct MethodRow {
    /// Its name in configs, manifests, sweeps and `--method`.
    pub name: &'static str,
    /// The learners (`learner.algo`) it runs with and why only those; `None`: every learner.
    pub learners: Option<(&'static [Algo], &'static str)>,
    /// Its own config section (`[ptdqn]`), stored resolved in its runs' manifests; `None`: it has none.
    pub section: Option<&'static str>,
    /// What `fame run --help` says of it.
    pub summary: &'static str,
    /// What it does at the start and end of every task.
    pub(crate) run: &'static dyn ContinualMethod,
}

/// Every method, in the order of `fame run --help`.
pub static METHODS: [MethodRow; 10] = [
    MethodRow { name: "fame", learners: None, section: None, summary: "adaptive meta warm-up, then meta integration at every task's end", run: &fame::Fame },
    MethodRow { name: "reset", learners: None, section: None, summary: "a fresh learner and optimiser at every task", run: &reset::Reset },
    MethodRow { name: "finetune", learners: None, section: Some("finetune"), summary: "the previous task's learner trained on", run: &finetune::Finetune },
    MethodRow {
        name: "largebuffer",
        learners: Some((&[Algo::Dqn], "its replay is rebuilt from byte observations")),
        section: Some("largebuffer"),
        summary: "finetune with a replay that keeps every task's transitions",
        run: &largebuffer::LargeBuffer,
    },
    MethodRow {
        name: "multihead",
        learners: Some((&[Algo::Dqn], "one Q-value head per task")),
        section: Some("multihead"),
        summary: "finetune of a shared trunk with a head per task",
        run: &multihead::MultiHead,
    },
    MethodRow {
        name: "average",
        learners: Some((&[Algo::Sac], "it averages the TD targets of earlier tasks' critics")),
        section: None,
        summary: "a fresh SAC learner whose TD targets average the earlier tasks' critics",
        run: &average::Average,
    },
    MethodRow {
        name: "ptdqn",
        learners: Some((&[Algo::Dqn], "its permanent and transient networks are Q-networks")),
        section: Some("ptdqn"),
        summary: "PT-DQN's permanent and transient networks, Q = P + T",
        run: &ptdqn::PtDqn,
    },
    MethodRow { name: "packnet", learners: None, section: Some("packnet"), summary: "weights owned, pruned and held task by task, a head per task", run: &packnet::PackNet },
    MethodRow {
        name: "progressivenet",
        learners: Some((&[Algo::Ppo, Algo::Sac], "its columns are PPO networks or SAC actors")),
        section: Some("progressivenet"),
        summary: "a new column per task with laterals from the earlier, held ones",
        run: &progressivenet::PROGRESSIVENET,
    },
    MethodRow {
        name: "componet",
        learners: Some((&[Algo::Ppo, Algo::Sac], "its modules are PPO networks or SAC actors")),
        section: None,
        summary: "a new module per task attending over the earlier, held modules' policies",
        run: &componet::COMPONET,
    },
];

/// The row of method `name`; an error names the methods there are.
pub fn of(name: &str) -> std::result::Result<&'static MethodRow, String> {
    METHODS.iter().find(|m| m.name == name).ok_or_else(|| format!("method `{name}` is not one fame knows: use {}", names("or")))
}

/// Every method's name, as a sentence's list: "a, b or c" (`conjunction` "or" / "and").
pub fn names(conjunction: &str) -> String {
    sentence(&METHODS.iter().map(|m| m.name).collect::<Vec<_>>(), conjunction)
}

/// Names as a sentence's list: "a", "a or b", "a, b or c".
fn sentence(names: &[&str], conjunction: &str) -> String {
    match names.split_last() {
        Some((last, [])) => last.to_string(),
        Some((last, rest)) => format!("{} {conjunction} {last}", rest.join(", ")),
        None => String::new(),
    }
}

/// `fame run --help`'s text for `--method`: every row's name, its learners and its summary.
pub fn help() -> String {
    let mut s = String::from("Override the config's method:");
    for m in &METHODS {
        let learners = m.learners.map(|(l, _)| format!(" ({})", l.iter().map(|a| a.as_str().to_uppercase()).collect::<Vec<_>>().join(", "))).unwrap_or_default();
        s += &format!("\n  {}{learners}: {}", m.name, m.summary);
    }
    s
}

/// Checks a config against what its method declares: the learners it runs with and its own settings.
pub(crate) fn check(cfg: &RunConfig, plan: Plan) -> std::result::Result<(), String> {
    let method = of(cfg.method.as_str())?;
    check_learner(method, cfg.learner.algo)?;
    method.run.check(cfg, plan)
}

/// Checks that `method` runs with the learner `algo` (`learner.algo`), saying which methods do if not.
fn check_learner(method: &MethodRow, algo: Algo) -> std::result::Result<(), String> {
    let Some((learners, why)) = method.learners else { return Ok(()) };
    if learners.contains(&algo) {
        return Ok(());
    }
    let others: Vec<&str> = METHODS.iter().filter(|m| m.learners.is_none_or(|(l, _)| l.contains(&algo))).map(|m| m.name).collect();
    let runs = sentence(&others, "or");
    Err(format!(
        "method = {} runs {} only ({why}); {} runs {runs}",
        method.name,
        learners.iter().map(|l| l.as_str().to_uppercase()).collect::<Vec<_>>().join(" or "),
        algo.as_str().to_uppercase()
    ))
}

#[cfg(test)]
mod tests {
    use fame_trainers::Algo;

    use super::{help, of, METHODS};
    use crate::config::RunConfig;

    /// A config of `method` for a learner it runs with.
    fn config_of(method: &str, algo: Algo) -> String {
        let learner = match algo {
            Algo::Dqn => "sequence = [\"minatar/breakout\", \"minatar/freeway\"]\n[learner]\nalgo = \"dqn\"",
            Algo::Sac => "sequence = [\"gym/Pendulum-v1\", \"gym/Pendulum-v1\"]\n[learner]\nalgo = \"sac\"",
            Algo::Ppo => "sequence = [\"gym/CartPole-v1\", \"gym/CartPole-v0\"]\n[learner]\nalgo = \"ppo\"\npreset = \"cartpole\"",
        };
        format!("method = \"{method}\"\nsteps_per_task = 4096\n{learner}\n")
    }

    /// Every row is a method configs can name, with the learners it declares and none other, and a run
    /// of it stores its own section (the row's `section`) and no other method's.
    #[test]
    fn every_row_is_a_method_with_its_learners_and_its_section() {
        let sections: Vec<&str> = METHODS.iter().filter_map(|m| m.section).collect();
        for m in &METHODS {
            assert!(std::ptr::eq(of(m.name).unwrap(), m), "{}: one row per name", m.name);
            assert!(help().contains(&format!("\n  {}", m.name)), "{}: in fame run --help", m.name);
            for algo in Algo::ALL {
                let runs = m.learners.is_none_or(|(l, _)| l.contains(&algo));
                let parsed = RunConfig::parse(&config_of(m.name, algo), "x.toml");
                assert_eq!(parsed.is_ok(), runs, "{} with {algo}: {:?}", m.name, parsed.err());
                let Ok(cfg) = parsed else { continue };
                let stored = serde_json::to_value(cfg.resolved().unwrap()).unwrap();
                let set: Vec<&str> = sections.iter().copied().filter(|s| stored.get(s).is_some()).collect();
                assert_eq!(set, m.section.into_iter().collect::<Vec<_>>(), "{} with {algo}: the sections its runs store", m.name);
            }
        }
        let err = RunConfig::parse(&config_of("nope", Algo::Dqn), "x.toml").unwrap_err().to_string();
        assert!(err.contains("method `nope` is not one fame knows") && err.contains("componet"), "{err}");
    }

    /// FAME's meta buffer is sized with the run before it starts: `min(meta.capacity, tasks x
    /// min(meta.last_n, steps_per_task))` states, each its observation bytes, action, task and targets, and
    /// one integration minibatch.
    #[test]
    fn fames_meta_buffer_is_sized_with_the_run() {
        use fame_storage::{Dtype, Space, Spaces};
        let cfg = RunConfig::parse(&format!("{}[meta]\nlast_n = 4096\n", config_of("fame", Algo::Dqn).replace("[learner]", "[learner]\npreset = \"minatar\"")), "x.toml").unwrap();
        let spaces = Spaces { observation: Space::Box { shape: vec![10, 10, 7], dtype: Dtype::Bool, low: 0.into(), high: 1.into() }, action: Space::Discrete { n: 6 } };
        let plan = cfg.plan().unwrap();
        let buffers = of("fame").unwrap().run.buffers(&cfg, plan, &spaces);
        // 2 tasks x 4,096 states (under the 100,000 capacity) x (700 + 8 + 2 + 6 x 4) bytes; 64 x 700 floats.
        assert_eq!(buffers.iter().map(|b| b.1).collect::<Vec<_>>(), [8192 * 734, 64 * 4 * 700]);
        assert!(buffers[0].0.contains("meta.capacity") && buffers[1].0.contains("meta.batch_size"));
        assert!(of("reset").unwrap().run.buffers(&cfg, plan, &spaces).is_empty());
        // A task gives at most its own steps: a last_n beyond them sizes nothing more.
        let long = RunConfig::parse(&format!("{}[meta]\nlast_n = 1000000000\ncapacity = 1000000000\n", config_of("fame", Algo::Dqn)), "x.toml").unwrap();
        assert_eq!(of("fame").unwrap().run.buffers(&long, plan, &spaces)[0].1, 8192 * 734);
    }
}
