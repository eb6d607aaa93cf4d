//! Task sequences: the FAME paper's, by name, and user-defined ones from a list of ids.
//!
//! | name | tasks | what |
//! | --- | --- | --- |
//! | `minatar-1` .. `minatar-10` | 7 | the paper's 10 MinAtar sequences (appendix, "Sequences of Tasks: MinAtar"), games in the printed order |
//! | `metaworld-1` .. `metaworld-3` | 10 | the paper's 3 Meta-World sequences (from Chung et al. 2024), `-v2` names mapped to v3 |
//! | `cw10` | 10 | Continual World's CW10, the paper's additional Meta-World sequence |
//! | `ale-spaceinvaders` | 10 | `ALE/SpaceInvaders-v5` modes 0-9 in order |
//! | `ale-freeway` | 7 | `ALE/Freeway-v5` modes 0-6 in order |
//!
//! MinAtar tasks are `minatar/<game>?ramping=false&obs=shared7`: the three games share the 10x10x7
//! observation and the full 6-action set, as the paper's networks need one state and action space for all
//! tasks (its code does the same); sticky actions are the package's default (0.1) and difficulty ramping
//! is off, as the authors' `environment.py` sets it (it changes space_invaders only: no speed-up from
//! wave to wave). The paper lists the 10 sequences it drew at random and fixed; they are reproduced here
//! as printed, not regenerated.

use crate::registry::parse_id;
use crate::EnvError;

/// A named sequence.
#[derive(Clone, Copy, Debug)]
pub struct SequenceInfo {
    pub name: &'static str,
    pub description: &'static str,
    tasks: &'static [&'static str],
    kind: Kind,
}

#[derive(Clone, Copy, Debug)]
enum Kind {
    MinAtar,
    MetaWorld,
    SpaceInvaders,
    Freeway,
}

impl SequenceInfo {
    /// The environment ids of the sequence's tasks, in order.
    pub fn ids(&self) -> Vec<String> {
        match self.kind {
            Kind::MinAtar => self
                .tasks
                .iter()
                .map(|g| format!("minatar/{g}?ramping=false&obs=shared7"))
                .collect(),
            Kind::MetaWorld => self
                .tasks
                .iter()
                .map(|t| format!("metaworld/{t}"))
                .collect(),
            Kind::SpaceInvaders => (0..10)
                .map(|m| format!("ale/SpaceInvaders?mode={m}"))
                .collect(),
            Kind::Freeway => (0..7).map(|m| format!("ale/Freeway?mode={m}")).collect(),
        }
    }
}

const B: &str = "breakout";
const S: &str = "space_invaders";
const F: &str = "freeway";

/// The paper's MinAtar sequences, as printed in its appendix.
const MINATAR: [[&str; 7]; 10] = [
    [B, S, B, S, S, F, B],
    [S, B, B, S, S, B, B],
    [B, S, B, F, F, B, F],
    [F, B, S, B, B, B, S],
    [F, F, S, S, B, B, F],
    [F, S, F, F, B, S, B],
    [F, S, B, F, S, F, B],
    [B, S, F, B, S, F, B],
    [B, S, S, S, F, B, B],
    [F, B, F, S, F, B, F],
];

const METAWORLD_1: [&str; 10] = [
    "button-press",
    "plate-slide-back-side",
    "window-close",
    "plate-slide-side",
    "peg-unplug-side",
    "plate-slide-back",
    "coffee-button",
    "window-open",
    "handle-pull-side",
    "door-close",
];
const METAWORLD_2: [&str; 10] = [
    "plate-slide-back-side",
    "soccer",
    "sweep-into",
    "handle-pull-side",
    "plate-slide-side",
    "peg-unplug-side",
    "door-lock",
    "reach",
    "plate-slide-back",
    "coffee-button",
];
const METAWORLD_3: [&str; 10] = [
    "coffee-push",
    "button-press",
    "reach",
    "peg-unplug-side",
    "reach-wall",
    "door-close",
    "window-open",
    "handle-pull-side",
    "plate-slide-back-side",
    "soccer",
];
const CW10: [&str; 10] = [
    "hammer",
    "push-wall",
    "faucet-close",
    "push-back",
    "stick-pull",
    "handle-press-side",
    "push",
    "shelf-place",
    "window-close",
    "peg-unplug-side",
];

macro_rules! minatar {
    ($i:literal, $name:literal) => {
        SequenceInfo {
            name: $name,
            description: "MinAtar: the paper's sequence of breakout, space_invaders and freeway",
            tasks: &MINATAR[$i],
            kind: Kind::MinAtar,
        }
    };
}

/// Every named sequence.
pub const SEQUENCES: [SequenceInfo; 16] = [
    minatar!(0, "minatar-1"),
    minatar!(1, "minatar-2"),
    minatar!(2, "minatar-3"),
    minatar!(3, "minatar-4"),
    minatar!(4, "minatar-5"),
    minatar!(5, "minatar-6"),
    minatar!(6, "minatar-7"),
    minatar!(7, "minatar-8"),
    minatar!(8, "minatar-9"),
    minatar!(9, "minatar-10"),
    SequenceInfo {
        name: "metaworld-1",
        description: "Meta-World: the paper's first sequence (Chung et al. 2024)",
        tasks: &METAWORLD_1,
        kind: Kind::MetaWorld,
    },
    SequenceInfo {
        name: "metaworld-2",
        description: "Meta-World: the paper's second sequence (Chung et al. 2024)",
        tasks: &METAWORLD_2,
        kind: Kind::MetaWorld,
    },
    SequenceInfo {
        name: "metaworld-3",
        description: "Meta-World: the paper's third sequence (Chung et al. 2024)",
        tasks: &METAWORLD_3,
        kind: Kind::MetaWorld,
    },
    SequenceInfo {
        name: "cw10",
        description: "Meta-World: Continual World's CW10",
        tasks: &CW10,
        kind: Kind::MetaWorld,
    },
    SequenceInfo {
        name: "ale-spaceinvaders",
        description: "Atari: SpaceInvaders modes 0-9",
        tasks: &[],
        kind: Kind::SpaceInvaders,
    },
    SequenceInfo {
        name: "ale-freeway",
        description: "Atari: Freeway modes 0-6",
        tasks: &[],
        kind: Kind::Freeway,
    },
];

/// The names of the named sequences, in the order of [`SEQUENCES`].
pub fn sequence_names() -> Vec<&'static str> {
    SEQUENCES.iter().map(|s| s.name).collect()
}

/// The environment ids of a named sequence.
pub fn sequence(name: &str) -> Result<Vec<String>, EnvError> {
    SEQUENCES
        .iter()
        .find(|s| s.name == name)
        .map(SequenceInfo::ids)
        .ok_or_else(|| EnvError::UnknownSequence {
            name: name.into(),
            valid: sequence_names().into_iter().map(String::from).collect(),
        })
}

/// A user-defined sequence from a list of ids: every id is checked as [`check_id`] does (without
/// building the environment) and returned in its normalised form.
pub fn parse_sequence<S: AsRef<str>>(ids: &[S]) -> Result<Vec<String>, EnvError> {
    if ids.is_empty() {
        return Err(EnvError::BadSequence {
            reason: "it has no tasks".into(),
        });
    }
    ids.iter()
        .enumerate()
        .map(|(i, id)| {
            check_id(id.as_ref()).map_err(|e| EnvError::BadSequence {
                reason: format!("task {} of {}: {e}", i + 1, ids.len()),
            })
        })
        .collect()
}

/// Checks an id without building its environment (no Python is started) and returns it normalised:
/// surrounding spaces removed; MinAtar, Meta-World and ALE ids in the canonical form their environment
/// reports as [`crate::Env::id`] (`metaworld/button-press-v2` becomes `metaworld/button-press`);
/// `gym/` ids as given, once their options parse. Whether a `gym/` id or an ALE game exists is only
/// known when the environment is made.
pub fn check_id(id: &str) -> Result<String, EnvError> {
    let id = id.trim();
    let parsed = parse_id(id)?;
    let with_limit = |canonical: String| match parsed.max_steps {
        Some(n) => crate::time_limit::with_option(&canonical, &format!("max_steps={n}")),
        None => canonical,
    };
    match parsed.family {
        "minatar" => {
            use crate::minatar::{MinAtarConfig, MinAtarGame};
            let game = MinAtarGame::from_name(parsed.name).ok_or_else(|| EnvError::UnknownId {
                id: id.into(),
                valid: crate::MINATAR_IDS.map(String::from).to_vec(),
            })?;
            let config = MinAtarConfig::from_query(id, &parsed.query)?;
            if config.obs == crate::minatar::ObsLayout::Shared7 && game.channels() > 7 {
                return Err(EnvError::BadOption {
                    id: id.into(),
                    option: "obs=shared7".into(),
                    reason: format!(
                        "{} has {} channels, more than 7",
                        game.name(),
                        game.channels()
                    ),
                });
            }
            Ok(with_limit(config.id(game)))
        }
        #[cfg(feature = "gymnasium")]
        "metaworld" => {
            use crate::gym::metaworld;
            let task = metaworld::resolve_task(id, parsed.name)?;
            let config = metaworld::parse_config(id, &parsed.query)?;
            let canonical = metaworld::canonical_id(task, &config);
            Ok(match parsed.max_steps {
                Some(n) if n > metaworld::TASK_MAX_STEPS => {
                    return Err(EnvError::BadOption {
                        id: id.into(),
                        option: format!("max_steps={n}"),
                        reason: format!(
                            "Meta-World tasks end at {} steps",
                            metaworld::TASK_MAX_STEPS
                        ),
                    })
                }
                Some(n) if n != metaworld::DEFAULT_MAX_STEPS => with_limit(canonical),
                _ => canonical,
            })
        }
        #[cfg(feature = "gymnasium")]
        "ale" => {
            use crate::gym::ale;
            ale::check_game(id, parsed.name)?;
            Ok(with_limit(
                ale::AleConfig::from_query(id, &parsed.query)?.id(parsed.name),
            ))
        }
        #[cfg(feature = "gymnasium")]
        _ => {
            crate::gym::parse_pairs(id, &parsed.query)?;
            Ok(id.to_string())
        }
        #[cfg(not(feature = "gymnasium"))]
        _ => Err(EnvError::NeedsBridge { id: id.into() }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn named_sequences_have_their_lengths() {
        for (name, len) in [
            ("minatar-1", 7),
            ("minatar-10", 7),
            ("metaworld-1", 10),
            ("metaworld-3", 10),
            ("cw10", 10),
            ("ale-spaceinvaders", 10),
            ("ale-freeway", 7),
        ] {
            assert_eq!(sequence(name).unwrap().len(), len, "{name}");
        }
        assert_eq!(sequence_names().len(), 16);
        assert_eq!(
            sequence("minatar-1").unwrap()[..2],
            [
                "minatar/breakout?ramping=false&obs=shared7",
                "minatar/space_invaders?ramping=false&obs=shared7"
            ]
        );
        assert_eq!(sequence("ale-freeway").unwrap()[6], "ale/Freeway?mode=6");
        assert_eq!(sequence("cw10").unwrap()[0], "metaworld/hammer");
        let err = sequence("minatar-11").unwrap_err().to_string();
        assert!(err.contains("minatar-11") && err.contains("cw10"), "{err}");
    }

    #[test]
    #[cfg(feature = "gymnasium")]
    fn every_named_sequence_is_valid_and_canonical() {
        for name in sequence_names() {
            let ids = sequence(name).unwrap();
            assert_eq!(parse_sequence(&ids).unwrap(), ids, "{name}");
        }
    }

    #[test]
    fn the_minatar_sequences_are_the_papers() {
        // Appendix: every sequence has 7 tasks of the three games; sequence 2 has no freeway.
        let games: Vec<Vec<String>> = (1..=10)
            .map(|i| sequence(&format!("minatar-{i}")).unwrap())
            .collect();
        assert!(games.iter().flatten().all(|id| [B, S, F]
            .iter()
            .any(|g| id == &format!("minatar/{g}?ramping=false&obs=shared7"))));
        assert!(!games[1].iter().any(|id| id.contains(F)));
        assert_eq!(
            games[9].iter().filter(|id| id.contains(F)).count(),
            4,
            "sequence 10 has freeway four times"
        );
    }

    #[test]
    #[cfg(feature = "gymnasium")]
    fn user_sequences_are_checked_and_normalised() {
        let ids = parse_sequence(&[
            " minatar/breakout?obs=own ",
            "metaworld/button-press-v2",
            "metaworld/reach-v3?max_steps=200",
            "ale/Freeway?mode=3&sticky=0.25",
            "gym/CartPole-v1?max_episode_steps=50",
            "minatar/freeway?max_steps=300",
        ])
        .unwrap();
        assert_eq!(
            ids,
            [
                "minatar/breakout",
                "metaworld/button-press",
                "metaworld/reach",
                "ale/Freeway?mode=3",
                "gym/CartPole-v1?max_episode_steps=50",
                "minatar/freeway?max_steps=300",
            ]
        );
        for (bad, needle) in [
            (vec!["minatar/breakout", "metaworld/fly"], "task 2 of 2"),
            (vec!["metaworld/fly"], "unknown task `fly`"),
            (vec!["minatar/seaquest?obs=shared7"], "10 channels"),
            (vec!["ale/freeway"], "unknown task"),
            (vec!["ale/Freeway?mode=x"], "integer"),
            (vec!["metaworld/reach?max_steps=501"], "500"),
            (vec!["gym/CartPole-v1?x"], "key=value"),
        ] {
            let err = parse_sequence(&bad).unwrap_err().to_string();
            assert!(err.contains(needle), "{bad:?}: {err}");
        }
        let empty: [&str; 0] = [];
        assert!(parse_sequence(&empty)
            .unwrap_err()
            .to_string()
            .contains("no tasks"));
    }
}
