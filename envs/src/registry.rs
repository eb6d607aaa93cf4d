use crate::minatar::{make_minatar, MinAtarConfig, MinAtarGame};
use crate::time_limit::TimeLimit;
use crate::{Env, EnvError};

/// The ids of the native MinAtar games; each takes options after `?`, e.g.
/// `minatar/breakout?sticky=0.1&ramping=true&actions=full&obs=own` (those are the defaults).
pub const MINATAR_IDS: [&str; 5] = [
    "minatar/breakout",
    "minatar/space_invaders",
    "minatar/freeway",
    "minatar/asterix",
    "minatar/seaquest",
];

/// The id patterns [`make`] accepts, for error messages.
fn valid_ids() -> Vec<String> {
    let mut valid: Vec<String> = MINATAR_IDS.map(String::from).to_vec();
    valid.extend(["metaworld/<task>", "ale/<Game>", "gym/<gymnasium id>"].map(String::from));
    valid
}

/// An id taken apart: family, name, the options other than `max_steps`, and `max_steps`.
pub(crate) struct ParsedId<'a> {
    pub family: &'a str,
    pub name: &'a str,
    /// The query without `max_steps`, in the order given.
    pub query: String,
    pub max_steps: Option<u64>,
}

pub(crate) fn parse_id(id: &str) -> Result<ParsedId<'_>, EnvError> {
    let (path, query) = id.split_once('?').unwrap_or((id, ""));
    let unknown = || EnvError::UnknownId {
        id: id.into(),
        valid: valid_ids(),
    };
    let (family, name) = path.split_once('/').ok_or_else(unknown)?;
    if !matches!(family, "minatar" | "metaworld" | "ale" | "gym") || name.is_empty() {
        return Err(unknown());
    }
    let mut max_steps = None;
    let mut rest: Vec<&str> = Vec::new();
    for pair in query.split('&').filter(|p| !p.is_empty()) {
        match pair.split_once('=') {
            Some(("max_steps", value)) => {
                let bad = |reason: &str| EnvError::BadOption {
                    id: id.into(),
                    option: pair.into(),
                    reason: reason.into(),
                };
                if max_steps.is_some() {
                    return Err(bad("`max_steps` is given twice"));
                }
                let n = value
                    .parse::<u64>()
                    .ok()
                    .filter(|&n| n > 0)
                    .ok_or_else(|| bad("max_steps must be a positive integer"))?;
                max_steps = Some(n);
            }
            _ => rest.push(pair),
        }
    }
    Ok(ParsedId {
        family,
        name,
        query: rest.join("&"),
        max_steps,
    })
}

/// Builds the environment an id names: `<family>/<name>`, then optionally `?key=value&key=value`.
///
/// - `minatar/<game>`: native MinAtar ([`crate::minatar`]); options `sticky` (probability of repeating the
///   previous action, default 0.1), `ramping` (`true`|`false`, default true), `actions` (`full`|`minimal`,
///   default full), `obs` (`own`|`shared7`, default own).
/// - `metaworld/<task>`: a Meta-World goal-hidden task through the gymnasium bridge (`crate::gym::metaworld`),
///   `button-press`, `button-press-v2` or `button-press-v3`; episodes of 200 steps; option `goal_seed`.
/// - `ale/<Game>`: an ALE Atari game with the standard preprocessing (`crate::gym::ale`); options `mode`,
///   `sticky`, `clip_rewards`, ...
/// - `gym/<gymnasium id>`: `gymnasium.make(id, **options)`, the options parsed as bool, int, float or string.
///
/// Every id also takes `max_steps=N`: episodes truncated after N steps ([`TimeLimit`]).
pub fn make(id: &str) -> Result<Box<dyn Env>, EnvError> {
    let parsed = parse_id(id)?;
    let env: Box<dyn Env> = match parsed.family {
        "minatar" => {
            let game = MinAtarGame::from_name(parsed.name).ok_or_else(|| EnvError::UnknownId {
                id: id.into(),
                valid: valid_ids(),
            })?;
            make_minatar(game, &MinAtarConfig::from_query(id, &parsed.query)?)?
        }
        "metaworld" => return make_metaworld(id, &parsed),
        "ale" => make_ale(id, &parsed)?,
        _ => make_gym(id, &parsed)?,
    };
    Ok(match parsed.max_steps {
        Some(n) => Box::new(TimeLimit::new(env, n)?),
        None => env,
    })
}

#[cfg(feature = "gymnasium")]
fn make_metaworld(id: &str, parsed: &ParsedId<'_>) -> Result<Box<dyn Env>, EnvError> {
    use crate::gym::metaworld::{self, DEFAULT_MAX_STEPS, TASK_MAX_STEPS};
    let task = metaworld::resolve_task(id, parsed.name)?;
    let config = metaworld::parse_config(id, &parsed.query)?;
    let max_steps = parsed.max_steps.unwrap_or(DEFAULT_MAX_STEPS);
    if max_steps > TASK_MAX_STEPS {
        return Err(EnvError::BadOption {
            id: id.into(),
            option: format!("max_steps={max_steps}"),
            reason: format!("Meta-World tasks end at {TASK_MAX_STEPS} steps"),
        });
    }
    let env = metaworld::make_metaworld(id, task, &config)?;
    let mut canonical = metaworld::canonical_id(task, &config);
    if max_steps != DEFAULT_MAX_STEPS {
        canonical = crate::time_limit::with_option(&canonical, &format!("max_steps={max_steps}"));
    }
    Ok(Box::new(TimeLimit::with_id(env, max_steps, canonical)?))
}

#[cfg(feature = "gymnasium")]
fn make_ale(id: &str, parsed: &ParsedId<'_>) -> Result<Box<dyn Env>, EnvError> {
    use crate::gym::ale;
    ale::check_game(id, parsed.name)?;
    let config = ale::AleConfig::from_query(id, &parsed.query)?;
    ale::make_ale(id, parsed.name, &config)
}

#[cfg(feature = "gymnasium")]
fn make_gym(id: &str, parsed: &ParsedId<'_>) -> Result<Box<dyn Env>, EnvError> {
    crate::gym::make_gym(id, parsed.name, &parsed.query)
}

#[cfg(not(feature = "gymnasium"))]
fn make_metaworld(id: &str, _: &ParsedId<'_>) -> Result<Box<dyn Env>, EnvError> {
    Err(EnvError::NeedsBridge { id: id.into() })
}

#[cfg(not(feature = "gymnasium"))]
fn make_ale(id: &str, _: &ParsedId<'_>) -> Result<Box<dyn Env>, EnvError> {
    Err(EnvError::NeedsBridge { id: id.into() })
}

#[cfg(not(feature = "gymnasium"))]
fn make_gym(id: &str, _: &ParsedId<'_>) -> Result<Box<dyn Env>, EnvError> {
    Err(EnvError::NeedsBridge { id: id.into() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ActionRef, Bound, Dtype, ObsRef, Space, Step};

    #[test]
    fn every_game_is_made_with_its_spaces() {
        for (id, channels, actions) in [
            ("minatar/breakout", 4, 6),
            ("minatar/space_invaders", 6, 6),
            ("minatar/freeway", 7, 6),
            ("minatar/asterix", 4, 6),
            ("minatar/seaquest", 10, 6),
            ("minatar/breakout?actions=minimal", 4, 3),
            ("minatar/freeway?actions=minimal&obs=shared7", 7, 3),
            ("minatar/space_invaders?obs=shared7", 7, 6),
        ] {
            let env = make(id).unwrap();
            assert_eq!(env.id(), id);
            let planes = Space::Box {
                shape: vec![10, 10, channels],
                dtype: Dtype::Bool,
                low: Bound::Scalar(0.0),
                high: Bound::Scalar(1.0),
            };
            assert_eq!(env.observation_space(), &planes, "{id}");
            assert_eq!(env.action_space(), &Space::Discrete { n: actions }, "{id}");
            assert_eq!(env.max_episode_steps(), None);
            let ObsRef::U8(obs) = env.observation() else {
                panic!("{id}: MinAtar observations are bytes")
            };
            assert_eq!(obs.len(), 100 * channels);
        }
    }

    #[test]
    fn the_id_is_canonical() {
        let env = make("minatar/asterix?obs=own&sticky=0.25&ramping=true").unwrap();
        assert_eq!(env.id(), "minatar/asterix?sticky=0.25");
        assert_eq!(make(env.id()).unwrap().id(), env.id());
    }

    #[test]
    fn shared7_puts_the_own_channels_first() {
        let own = make("minatar/breakout").unwrap();
        let shared = make("minatar/breakout?obs=shared7").unwrap();
        let (ObsRef::U8(own), ObsRef::U8(shared)) = (own.observation(), shared.observation())
        else {
            unreachable!()
        };
        for cell in 0..100 {
            assert_eq!(
                &shared[cell * 7..cell * 7 + 4],
                &own[cell * 4..cell * 4 + 4]
            );
            assert_eq!(&shared[cell * 7 + 4..cell * 7 + 7], &[0, 0, 0]);
        }
    }

    #[test]
    fn unknown_ids_say_what_to_do() {
        let err = make("minatar/pong").err().unwrap().to_string();
        assert!(
            err.contains("`minatar/pong`") && err.contains("minatar/seaquest"),
            "{err}"
        );
        let err = make("breakout").err().unwrap().to_string();
        assert!(err.contains("valid ids are minatar/breakout"), "{err}");
        let err = make("minatar/breakout?sticky=2").err().unwrap().to_string();
        assert!(err.contains("sticky=2") && err.contains("[0, 1]"), "{err}");
        for id in ["pong/x", "gym/", "metaworld"] {
            let err = make(id).err().unwrap().to_string();
            assert!(err.contains("gym/<gymnasium id>"), "{err}");
        }
        for (id, needle) in [
            ("minatar/breakout?max_steps=0", "positive integer"),
            ("minatar/breakout?max_steps=x", "positive integer"),
            ("minatar/breakout?max_steps=3&max_steps=4", "twice"),
        ] {
            let err = make(id).err().unwrap().to_string();
            assert!(err.contains(needle) && err.contains(id), "{err}");
        }
    }

    #[test]
    #[cfg(not(feature = "gymnasium"))]
    fn without_the_bridge_its_ids_say_so() {
        for id in ["metaworld/reach", "ale/Freeway?mode=1", "gym/CartPole-v1"] {
            let err = make(id).err().unwrap().to_string();
            assert!(
                err.contains(id) && err.contains("`gymnasium` feature"),
                "{err}"
            );
        }
    }

    #[test]
    fn max_steps_truncates_any_env() {
        let mut env = make("minatar/freeway?max_steps=300&sticky=0").unwrap();
        assert_eq!(env.id(), "minatar/freeway?sticky=0&max_steps=300");
        assert_eq!(make(env.id()).unwrap().id(), env.id());
        assert_eq!(env.max_episode_steps(), Some(300));
        let mut plain = make("minatar/freeway?sticky=0").unwrap();
        for t in 1..=300 {
            let a = ActionRef::Discrete(2);
            let (s, p) = (env.step(a).unwrap(), plain.step(a).unwrap());
            assert_eq!(s.truncated, t == 300, "step {t}");
            assert_eq!((s.reward, s.terminated), (p.reward, p.terminated));
            assert_eq!(env.observation(), plain.observation());
        }
        let err = env.step(ActionRef::Discrete(0)).unwrap_err().to_string();
        assert!(
            err.contains("truncated at 300 steps") && err.contains("reset"),
            "{err}"
        );
        env.reset(None).unwrap();
        assert!(!env.step(ActionRef::Discrete(0)).unwrap().truncated);
        // A bad action is refused and not counted.
        let mut short = make("minatar/breakout?max_steps=2").unwrap();
        assert!(short.step(ActionRef::Discrete(9)).is_err());
        assert!(!short.step(ActionRef::Discrete(0)).unwrap().truncated);
        assert!(short.step(ActionRef::Discrete(0)).unwrap().truncated);
    }

    #[test]
    fn bad_actions_are_errors_that_change_nothing() {
        let mut env = make("minatar/breakout?actions=minimal").unwrap();
        let mut twin = make("minatar/breakout?actions=minimal").unwrap();
        for action in [
            ActionRef::Discrete(3),
            ActionRef::Discrete(-1),
            ActionRef::Continuous(&[0.5]),
        ] {
            let err = env.step(action).unwrap_err().to_string();
            assert!(
                err.contains(&format!("{action:?}")) && err.contains("Discrete(3)"),
                "{err}"
            );
        }
        // A refused action draws no random number: the two environments stay in step.
        for t in 0..200 {
            let a = ActionRef::Discrete(t % 3);
            let (s, u) = (env.step(a).unwrap(), twin.step(a).unwrap());
            assert_eq!(s, u);
            assert_eq!(env.observation(), twin.observation());
            if s.terminated {
                env.reset(None).unwrap();
                twin.reset(None).unwrap();
            }
        }
    }

    #[test]
    fn reseeding_replays_and_none_continues() {
        let mut env = make("minatar/seaquest").unwrap();
        let run = |env: &mut Box<dyn Env>| -> Vec<(Step, Vec<u8>)> {
            (0..300)
                .map(|t| {
                    let step = env.step(ActionRef::Discrete((t * 7 % 6) as i64)).unwrap();
                    if step.terminated {
                        env.reset(None).unwrap();
                    }
                    let ObsRef::U8(obs) = env.observation() else {
                        unreachable!()
                    };
                    (step, obs.to_vec())
                })
                .collect()
        };
        env.reset(Some(42)).unwrap();
        let first = run(&mut env);
        env.reset(Some(42)).unwrap();
        assert_eq!(run(&mut env), first);
        let mut fresh = make("minatar/seaquest").unwrap();
        fresh.reset(Some(42)).unwrap();
        assert_eq!(run(&mut fresh), first);
        // A fresh environment behaves as one reset with seed 0.
        let mut unseeded = make("minatar/seaquest").unwrap();
        env.reset(Some(0)).unwrap();
        assert_eq!(run(&mut unseeded), run(&mut env));
    }

    #[test]
    fn stepping_a_finished_episode_gives_nothing() {
        let mut env = make("minatar/breakout?sticky=0").unwrap();
        let mut step = env.step(ActionRef::Discrete(0)).unwrap();
        while !step.terminated {
            step = env.step(ActionRef::Discrete(0)).unwrap();
        }
        let ObsRef::U8(obs) = env.observation() else {
            unreachable!()
        };
        let last = obs.to_vec();
        let after = env.step(ActionRef::Discrete(1)).unwrap();
        assert_eq!(
            after,
            Step {
                reward: 0.0,
                terminated: true,
                truncated: false,
                success: None
            }
        );
        assert_eq!(env.observation(), ObsRef::U8(&last));
    }
}
