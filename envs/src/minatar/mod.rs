//! Native MinAtar: the five games of the Python `minatar` package 1.0.15, reproduced step for step.
//!
//! For the same seed and the same actions, observations, rewards and terminals equal those of
//! `env = minatar.Environment(game, sticky_action_prob, difficulty_ramping); env.seed(seed); env.reset()`
//! followed by `env.act(a)` per step and `env.reset()` after each terminal. That rests on drawing from the
//! same numpy legacy random stream with the same calls in the same order (`rng`), including the quirks of
//! the reference that are visible in observations. `envs/tests/minatar_differential.rs` checks it against
//! the Python package.
//!
//! Observations are 0/1 bytes in the C order of the `(10, 10, C)` array (row, column, channel).

mod asterix;
mod breakout;
mod freeway;
mod game;
mod rng;
mod seaquest;
mod space_invaders;

use std::fmt::Write as _;

use crate::{ActionRef, Bound, Dtype, Env, EnvError, ObsRef, Space, Step};
use game::{Action, Game, Planes};
use rng::LegacyRandom;

/// A MinAtar game.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MinAtarGame {
    Breakout,
    SpaceInvaders,
    Freeway,
    Asterix,
    Seaquest,
}

impl MinAtarGame {
    pub const ALL: [MinAtarGame; 5] = [
        MinAtarGame::Breakout,
        MinAtarGame::SpaceInvaders,
        MinAtarGame::Freeway,
        MinAtarGame::Asterix,
        MinAtarGame::Seaquest,
    ];

    /// The name the Python package uses, as in `minatar/<name>`.
    pub fn name(self) -> &'static str {
        match self {
            MinAtarGame::Breakout => "breakout",
            MinAtarGame::SpaceInvaders => "space_invaders",
            MinAtarGame::Freeway => "freeway",
            MinAtarGame::Asterix => "asterix",
            MinAtarGame::Seaquest => "seaquest",
        }
    }

    pub fn from_name(name: &str) -> Option<MinAtarGame> {
        MinAtarGame::ALL.into_iter().find(|g| g.name() == name)
    }

    /// The number of the game's own observation channels.
    pub fn channels(self) -> usize {
        match self {
            MinAtarGame::Breakout => breakout::Breakout::CHANNELS,
            MinAtarGame::SpaceInvaders => space_invaders::SpaceInvaders::CHANNELS,
            MinAtarGame::Freeway => freeway::Freeway::CHANNELS,
            MinAtarGame::Asterix => asterix::Asterix::CHANNELS,
            MinAtarGame::Seaquest => seaquest::Seaquest::CHANNELS,
        }
    }

    /// The game's minimal action set, as indices into the full set (n, l, u, r, d, f).
    pub fn minimal_actions(self) -> &'static [u8] {
        match self {
            MinAtarGame::Breakout => &[0, 1, 3],
            MinAtarGame::SpaceInvaders => &[0, 1, 3, 5],
            MinAtarGame::Freeway => &[0, 2, 4],
            MinAtarGame::Asterix => &[0, 1, 2, 3, 4],
            MinAtarGame::Seaquest => &[0, 1, 2, 3, 4, 5],
        }
    }
}

/// Which actions the agent chooses from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActionSet {
    /// All six actions, whatever the game (MinAtar's default).
    Full,
    /// Only the actions that have an effect in the game, in the order of [`MinAtarGame::minimal_actions`].
    Minimal,
}

/// How the observation is laid out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObsLayout {
    /// The game's own channels.
    Own,
    /// Seven channels whatever the game, the game's own first and the rest zero, so that breakout,
    /// space_invaders and freeway share one observation space as in the FAME paper's code.
    Shared7,
}

/// The options of a MinAtar environment; the defaults are those of the Python package.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MinAtarConfig {
    /// The probability that the previous action is repeated instead of the chosen one.
    pub sticky: f64,
    /// Whether the games that ramp difficulty (space_invaders, asterix, seaquest) do so.
    pub ramping: bool,
    pub actions: ActionSet,
    pub obs: ObsLayout,
}

impl Default for MinAtarConfig {
    fn default() -> Self {
        MinAtarConfig {
            sticky: 0.1,
            ramping: true,
            actions: ActionSet::Full,
            obs: ObsLayout::Own,
        }
    }
}

const OPTIONS_HELP: &str = "valid options are sticky=<probability in [0, 1]>, ramping=true|false, \
                            actions=full|minimal, obs=own|shared7";

impl MinAtarConfig {
    /// Parses the query part of an id (`sticky=0.1&ramping=false`); `id` is the whole id, for messages.
    pub fn from_query(id: &str, query: &str) -> Result<MinAtarConfig, EnvError> {
        let mut config = MinAtarConfig::default();
        let mut seen: Vec<&str> = Vec::new();
        for pair in query.split('&').filter(|p| !p.is_empty()) {
            let bad = |reason: String| EnvError::BadOption {
                id: id.into(),
                option: pair.into(),
                reason,
            };
            let Some((key, value)) = pair.split_once('=') else {
                return Err(bad(format!("expected key=value; {OPTIONS_HELP}")));
            };
            if seen.contains(&key) {
                return Err(bad(format!("`{key}` is given twice")));
            }
            seen.push(key);
            match key {
                "sticky" => {
                    config.sticky = value
                        .parse::<f64>()
                        .ok()
                        .filter(|p| (0.0..=1.0).contains(p))
                        .ok_or_else(|| bad("sticky must be a probability in [0, 1]".into()))?;
                }
                "ramping" => {
                    config.ramping = match value {
                        "true" => true,
                        "false" => false,
                        _ => return Err(bad("ramping must be true or false".into())),
                    };
                }
                "actions" => {
                    config.actions = match value {
                        "full" => ActionSet::Full,
                        "minimal" => ActionSet::Minimal,
                        _ => return Err(bad("actions must be full or minimal".into())),
                    };
                }
                "obs" => {
                    config.obs = match value {
                        "own" => ObsLayout::Own,
                        "shared7" => ObsLayout::Shared7,
                        _ => return Err(bad("obs must be own or shared7".into())),
                    };
                }
                _ => return Err(bad(format!("unknown option; {OPTIONS_HELP}"))),
            }
        }
        Ok(config)
    }

    /// The canonical id of `game` with these options: the options that differ from the defaults, in a
    /// fixed order.
    pub fn id(&self, game: MinAtarGame) -> String {
        let defaults = MinAtarConfig::default();
        let mut options = Vec::new();
        if self.sticky != defaults.sticky {
            options.push(format!("sticky={}", self.sticky));
        }
        if self.ramping != defaults.ramping {
            options.push(format!("ramping={}", self.ramping));
        }
        if self.actions == ActionSet::Minimal {
            options.push("actions=minimal".into());
        }
        if self.obs == ObsLayout::Shared7 {
            options.push("obs=shared7".into());
        }
        let mut id = format!("minatar/{}", game.name());
        for (i, option) in options.iter().enumerate() {
            let _ = write!(id, "{}{option}", if i == 0 { '?' } else { '&' });
        }
        id
    }
}

/// Builds a MinAtar environment, reset as by `reset(Some(0))`.
pub fn make_minatar(game: MinAtarGame, config: &MinAtarConfig) -> Result<Box<dyn Env>, EnvError> {
    let id = config.id(game);
    if !(0.0..=1.0).contains(&config.sticky) {
        return Err(EnvError::BadOption {
            id,
            option: format!("sticky={}", config.sticky),
            reason: "sticky must be a probability in [0, 1]".into(),
        });
    }
    if config.obs == ObsLayout::Shared7 && game.channels() > SHARED_CHANNELS {
        return Err(EnvError::BadOption {
            id,
            option: "obs=shared7".into(),
            reason: format!(
                "{} has {} channels, more than 7",
                game.name(),
                game.channels()
            ),
        });
    }
    Ok(match game {
        MinAtarGame::Breakout => Box::new(MinAtar::<breakout::Breakout>::new(game, id, config)),
        MinAtarGame::SpaceInvaders => Box::new(MinAtar::<space_invaders::SpaceInvaders>::new(
            game, id, config,
        )),
        MinAtarGame::Freeway => Box::new(MinAtar::<freeway::Freeway>::new(game, id, config)),
        MinAtarGame::Asterix => Box::new(MinAtar::<asterix::Asterix>::new(game, id, config)),
        MinAtarGame::Seaquest => Box::new(MinAtar::<seaquest::Seaquest>::new(game, id, config)),
    })
}

const SHARED_CHANNELS: usize = 7;
const FULL_ACTIONS: [u8; 6] = [0, 1, 2, 3, 4, 5];

/// A game behind MinAtar's `Environment` wrapper: sticky actions, the action set and the observation.
struct MinAtar<G: Game> {
    id: String,
    game: G,
    rng: LegacyRandom,
    sticky: f64,
    /// The full-set action taken last; like the reference, it carries over `reset(None)`.
    last_action: u8,
    /// Maps the agent's action index to the full action set.
    actions: &'static [u8],
    terminated: bool,
    obs: Box<[u8]>,
    channels: usize,
    observation_space: Space,
    action_space: Space,
}

impl<G: Game> MinAtar<G> {
    fn new(game: MinAtarGame, id: String, config: &MinAtarConfig) -> Self {
        let channels = match config.obs {
            ObsLayout::Own => G::CHANNELS,
            ObsLayout::Shared7 => SHARED_CHANNELS,
        };
        let actions: &'static [u8] = match config.actions {
            ActionSet::Full => &FULL_ACTIONS,
            ActionSet::Minimal => game.minimal_actions(),
        };
        let mut env = MinAtar {
            id,
            game: G::new(config.ramping),
            rng: LegacyRandom::new(0),
            sticky: config.sticky,
            last_action: 0,
            actions,
            terminated: false,
            obs: vec![0; 100 * channels].into_boxed_slice(),
            channels,
            observation_space: Space::Box {
                shape: vec![10, 10, channels],
                dtype: Dtype::Bool,
                low: Bound::Scalar(0.0),
                high: Bound::Scalar(1.0),
            },
            action_space: Space::Discrete {
                n: actions.len() as u64,
            },
        };
        env.start_episode();
        env
    }

    fn start_episode(&mut self) {
        self.game.reset(&mut self.rng);
        self.terminated = false;
        self.render();
    }

    fn render(&mut self) {
        self.obs.fill(0);
        self.game.render(&mut Planes {
            buf: &mut self.obs,
            channels: self.channels,
        });
    }
}

impl<G: Game> Env for MinAtar<G> {
    fn id(&self) -> &str {
        &self.id
    }

    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn max_episode_steps(&self) -> Option<u64> {
        None
    }

    /// `Some(seed)` gives the trajectory of a fresh reference environment seeded with `seed` (the
    /// previous action is forgotten too); `None` continues the random stream as the reference's
    /// `reset()` does.
    fn reset(&mut self, seed: Option<u64>) -> Result<(), EnvError> {
        if let Some(seed) = seed {
            self.rng = LegacyRandom::new(seed);
            self.last_action = 0;
        }
        self.start_episode();
        Ok(())
    }

    fn observation(&self) -> ObsRef<'_> {
        ObsRef::U8(&self.obs)
    }

    /// Stepping a finished episode behaves as the reference does: it draws the sticky-action number,
    /// remembers the action, and returns reward 0 with `terminated` still set.
    fn step(&mut self, action: ActionRef<'_>) -> Result<Step, EnvError> {
        let chosen = match action {
            ActionRef::Discrete(a) => usize::try_from(a)
                .ok()
                .and_then(|a| self.actions.get(a))
                .copied(),
            ActionRef::Continuous(_) => None,
        }
        .ok_or_else(|| EnvError::BadAction {
            id: self.id.clone(),
            action: format!("{action:?}"),
            space: Box::new(self.action_space.clone()),
        })?;
        // The reference draws this number on every step, whatever the probability.
        if self.rng.rand() >= self.sticky {
            self.last_action = chosen;
        }
        let mut reward = 0;
        if !self.terminated {
            let (r, terminal) = self
                .game
                .act(Action::from_index(self.last_action), &mut self.rng);
            reward = r;
            self.terminated = terminal;
            self.render();
        }
        Ok(Step {
            reward: f64::from(reward),
            terminated: self.terminated,
            truncated: false,
            success: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_parse_and_round_trip_through_the_id() {
        let config =
            MinAtarConfig::from_query("x", "sticky=0.25&ramping=false&actions=minimal&obs=shared7")
                .unwrap();
        assert_eq!(
            config,
            MinAtarConfig {
                sticky: 0.25,
                ramping: false,
                actions: ActionSet::Minimal,
                obs: ObsLayout::Shared7
            }
        );
        assert_eq!(
            config.id(MinAtarGame::Freeway),
            "minatar/freeway?sticky=0.25&ramping=false&actions=minimal&obs=shared7"
        );
        assert_eq!(
            MinAtarConfig::default().id(MinAtarGame::Seaquest),
            "minatar/seaquest"
        );
        let explicit_defaults =
            MinAtarConfig::from_query("x", "sticky=0.1&ramping=true&actions=full&obs=own");
        assert_eq!(explicit_defaults.unwrap(), MinAtarConfig::default());
    }

    #[test]
    fn bad_options_are_named() {
        for (query, needle) in [
            ("sticky=1.5", "probability"),
            ("sticky=abc", "probability"),
            ("ramping=yes", "true or false"),
            ("actions=some", "full or minimal"),
            ("obs=rgb", "own or shared7"),
            ("speed=2", "unknown option"),
            ("sticky", "key=value"),
            ("sticky=0&sticky=0.1", "twice"),
        ] {
            let id = format!("minatar/breakout?{query}");
            let err = MinAtarConfig::from_query(&id, query)
                .unwrap_err()
                .to_string();
            assert!(err.contains(needle) && err.contains(&id), "{query}: {err}");
        }
    }

    #[test]
    fn shared7_is_refused_for_games_with_more_channels() {
        let config = MinAtarConfig {
            obs: ObsLayout::Shared7,
            ..MinAtarConfig::default()
        };
        let err = make_minatar(MinAtarGame::Seaquest, &config)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("seaquest has 10 channels"), "{err}");
        assert!(make_minatar(MinAtarGame::Asterix, &config).is_ok());
    }
}
