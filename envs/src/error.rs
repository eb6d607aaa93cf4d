use crate::Space;

/// Why an environment could not be built or stepped.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EnvError {
    #[error(
        "unknown environment id `{id}`: valid ids are {} (with options after `?`)",
        valid.join(", ")
    )]
    UnknownId { id: String, valid: Vec<String> },

    /// A `metaworld/...` or `ale/...` id names no task or game that exists.
    #[error("unknown task `{task}` in environment id `{id}`: valid ones are {}", valid.join(", "))]
    UnknownTask {
        id: String,
        task: String,
        valid: Vec<String>,
    },

    /// The id needs the gymnasium bridge, and this build of fame-envs leaves it out.
    #[error(
        "environment `{id}` needs the gymnasium bridge, which this build of fame-envs leaves out: \
         build it with the `gymnasium` feature (on by default)"
    )]
    NeedsBridge { id: String },

    #[error("bad option `{option}` in environment id `{id}`: {reason}")]
    BadOption {
        id: String,
        option: String,
        reason: String,
    },

    #[error("action {action} is not in the action space {space} of `{id}`")]
    BadAction {
        id: String,
        action: String,
        space: Box<Space>,
    },

    /// The episode ended by its time limit; the environment must be reset before it is stepped again.
    #[error(
        "`{id}` was stepped after its episode was truncated at {max_steps} steps: reset it first"
    )]
    EpisodeOver { id: String, max_steps: u64 },

    /// The embedded Python interpreter of the gymnasium bridge could not start.
    #[error("the gymnasium bridge cannot use the Python environment of {python}: {reason}")]
    PythonUnavailable { python: String, reason: String },

    /// A Python package the environment needs cannot be imported.
    #[error(
        "`{id}` needs the Python package `{package}`, which {python} cannot import ({message}): run \
         scripts/setup.sh, which installs scripts/requirements.txt into <workspace>/.venv, or set \
         FAME_PYTHON to a python that has it"
    )]
    MissingPackage {
        id: String,
        package: String,
        python: String,
        message: String,
    },

    /// Python raised an exception while building, resetting or stepping the environment.
    #[error("`{id}`: Python raised {message}")]
    Python { id: String, message: String },

    /// The environment's observation or action space has no counterpart in [`Space`].
    #[error("`{id}` has a {which} space fame cannot represent: {space}")]
    UnsupportedSpace {
        id: String,
        which: &'static str,
        space: String,
    },

    #[error("unknown task sequence `{name}`: valid ones are {}", valid.join(", "))]
    UnknownSequence { name: String, valid: Vec<String> },

    /// A user-defined sequence is empty or one of its ids is not valid.
    #[error("bad task sequence: {reason}")]
    BadSequence { reason: String },
}
