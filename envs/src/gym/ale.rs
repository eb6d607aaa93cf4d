//! Atari games of ALE (`ale_py`, registered with gymnasium) with the standard preprocessing of the FAME
//! paper's Atari code: noop reset, frame skip with max-pooling, episodic life, fire reset, reward
//! clipping, 84x84 grey, a stack of 4 frames.
//!
//! `ale/<Game>?mode=M` makes `gymnasium.make("ALE/<Game>-v5", mode=M, frameskip=1,
//! repeat_action_probability=sticky, full_action_space=...)` and drives its `ALEInterface` directly;
//! the preprocessing runs here, in Rust, on the emulator's grey screen. Doing it in Rust rather than
//! stacking gymnasium wrappers saves the Python work of five wrapper layers per step (and gymnasium's
//! `AtariPreprocessing` and `ResizeObservation` need OpenCV, which the project's environment does not
//! have); `envs/bench/ale_reference.py` is the same pipeline in Python, which the tests compare against
//! frame for frame and the benchmark times.
//!
//! One agent step (`skip` = 4 by default): the action is played for `skip` emulator steps of
//! `frameskip` frames each (1 by default; gymnasium's v5 default, and the paper's code, is 4: see
//! `frameskip` below), the rewards summed; the observation is the pixel-wise maximum of the grey screens
//! after the last two emulator steps (after the one the game ended on, alone, when it ended earlier),
//! resized to 84x84 by area averaging (OpenCV's `INTER_AREA`, computed exactly in integers and rounded
//! half up), pushed onto the stack of the last 4 (oldest first, shape (4, 84, 84)).
//!
//! - Noop reset: a hard reset plays a uniform number in 1..=`noop_max` (30) of NOOP emulator steps,
//!   drawn from the gymnasium environment's `np_random` (seeded by `reset(seed=...)`).
//! - Episodic life (`episodic_life=true`): losing a life ends the episode (`terminated`); the next
//!   `reset(None)` then continues the same game with one NOOP agent step instead of restarting it, as
//!   stable-baselines3's `EpisodicLifeEnv` does. Only a real game over (or ALE's truncation at 108,000
//!   frames) restarts the game; `reset(Some(seed))` always does.
//! - Fire reset (games whose action 1 is FIRE, e.g. SpaceInvaders; not Freeway): every reset then
//!   plays actions 1 and 2 for one agent step each, resetting again if that ends the episode.
//! - Reward clipping (`clip_rewards=true`, for training): the reward is the sign of the summed raw
//!   reward, -1, 0 or 1. The raw score is then lost: evaluate returns with `clip_rewards=false`.
//! - Sticky actions (`sticky`, default 0.25): ALE repeats the previous action on each frame with this
//!   probability. 0.25 is the v5 default (Machado et al. 2018) and what the paper's code ran with (it
//!   calls `gym.make("ALE/<Game>-v5", mode=m)` with no override).

use pyo3::intern;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use super::buffer::View;
use super::python::{self, python_error};
use crate::{ActionRef, Bound as Limit, Dtype, Env, EnvError, ObsRef, Space, Step};

/// The side of the square, grey observation frames.
pub const SCREEN: usize = 84;
/// The number of stacked frames.
pub const STACK: usize = 4;

/// The options of `ale/<Game>?...`; the defaults are those of the paper's Atari code, except where said.
#[derive(Clone, Debug, PartialEq)]
pub struct AleConfig {
    /// The game mode (`None`: the game's default mode).
    pub mode: Option<i64>,
    pub difficulty: Option<i64>,
    /// ALE's `repeat_action_probability`.
    pub sticky: f64,
    pub clip_rewards: bool,
    pub episodic_life: bool,
    pub fire_reset: bool,
    pub noop_max: u32,
    /// Emulator steps per agent step, max-pooled over the last two (`MaxAndSkip`).
    pub skip: u32,
    /// Frames per emulator step (ALE v5's own `frameskip`). 1 is the standard preprocessing (4 frames per
    /// agent step); the paper's code kept v5's default of 4 under its `MaxAndSkip(4)`, so its agent
    /// steps were 16 frames and its noops 4 frames each: `frameskip=4` reproduces that.
    pub frameskip: u32,
    /// All 18 actions instead of the game's minimal set.
    pub full_action_space: bool,
}

impl Default for AleConfig {
    fn default() -> Self {
        AleConfig {
            mode: None,
            difficulty: None,
            sticky: 0.25,
            clip_rewards: true,
            episodic_life: true,
            fire_reset: true,
            noop_max: 30,
            skip: 4,
            frameskip: 1,
            full_action_space: false,
        }
    }
}

const OPTIONS_HELP: &str = "valid options are mode=<int>, difficulty=<int>, sticky=<probability>, \
                            clip_rewards=true|false, episodic_life=true|false, fire_reset=true|false, \
                            noop_max=<int>, skip=<int >= 1>, frameskip=<int >= 1>, \
                            full_action_space=true|false, max_steps=<int>";

impl AleConfig {
    /// Parses the options after `?` (without `max_steps`).
    pub fn from_query(id: &str, query: &str) -> Result<AleConfig, EnvError> {
        let mut c = AleConfig::default();
        for (key, value) in super::parse_pairs(id, query)? {
            let bad = |reason: &str| EnvError::BadOption {
                id: id.into(),
                option: format!("{key}={value}"),
                reason: reason.into(),
            };
            let boolean = || match value {
                "true" => Ok(true),
                "false" => Ok(false),
                _ => Err(bad(&format!("{key} must be true or false"))),
            };
            let positive = || {
                value
                    .parse::<u32>()
                    .ok()
                    .filter(|&v| v >= 1)
                    .ok_or_else(|| bad(&format!("{key} must be a positive integer")))
            };
            match key {
                "mode" => c.mode = Some(value.parse().map_err(|_| bad("mode must be an integer"))?),
                "difficulty" => {
                    c.difficulty = Some(
                        value
                            .parse()
                            .map_err(|_| bad("difficulty must be an integer"))?,
                    )
                }
                "sticky" => {
                    c.sticky = value
                        .parse::<f64>()
                        .ok()
                        .filter(|p| (0.0..=1.0).contains(p))
                        .ok_or_else(|| bad("sticky must be a probability in [0, 1]"))?
                }
                "clip_rewards" => c.clip_rewards = boolean()?,
                "episodic_life" => c.episodic_life = boolean()?,
                "fire_reset" => c.fire_reset = boolean()?,
                "full_action_space" => c.full_action_space = boolean()?,
                "noop_max" => {
                    c.noop_max = value
                        .parse()
                        .map_err(|_| bad("noop_max must be a non-negative integer"))?
                }
                "skip" => c.skip = positive()?,
                "frameskip" => c.frameskip = positive()?,
                _ => return Err(bad(&format!("unknown option; {OPTIONS_HELP}"))),
            }
        }
        Ok(c)
    }

    /// The canonical id: the options that differ from the defaults, in a fixed order.
    pub fn id(&self, game: &str) -> String {
        let d = AleConfig::default();
        let mut options = Vec::new();
        if let Some(m) = self.mode {
            options.push(format!("mode={m}"));
        }
        if let Some(x) = self.difficulty {
            options.push(format!("difficulty={x}"));
        }
        if self.sticky != d.sticky {
            options.push(format!("sticky={}", self.sticky));
        }
        if self.clip_rewards != d.clip_rewards {
            options.push(format!("clip_rewards={}", self.clip_rewards));
        }
        if self.episodic_life != d.episodic_life {
            options.push(format!("episodic_life={}", self.episodic_life));
        }
        if self.fire_reset != d.fire_reset {
            options.push(format!("fire_reset={}", self.fire_reset));
        }
        if self.noop_max != d.noop_max {
            options.push(format!("noop_max={}", self.noop_max));
        }
        if self.skip != d.skip {
            options.push(format!("skip={}", self.skip));
        }
        if self.frameskip != d.frameskip {
            options.push(format!("frameskip={}", self.frameskip));
        }
        if self.full_action_space != d.full_action_space {
            options.push(format!("full_action_space={}", self.full_action_space));
        }
        let mut id = format!("ale/{game}");
        for (i, o) in options.iter().enumerate() {
            id.push(if i == 0 { '?' } else { '&' });
            id.push_str(o);
        }
        id
    }
}

/// Area-averaging resize with integer weights: output pixel x of a row of `w_in` pixels covers input
/// span [x*w_in, (x+1)*w_in) in units of 1/w_out pixel, input pixel i covers [i*w_out, (i+1)*w_out);
/// the weight is the overlap, and the weights of an output sum to w_in (likewise for rows). The result,
/// sum / (w_in * h_in) rounded half up, is exact: all arithmetic is on integers.
pub(crate) struct AreaResize {
    w_in: usize,
    w_out: usize,
    h_out: usize,
    /// Per output row: the first input row and the weights of the rows from there.
    rows: Vec<Taps>,
    /// Per output column, `kx` (index, weight) pairs; unused ones have weight 0 and a valid index.
    cols: Vec<(usize, u32)>,
    kx: usize,
    /// The vertically resized image, (h_out, w_in); its sums (at most 255 * h_in) fit 16 bits.
    tmp: Vec<u16>,
    /// Division by w_in * h_in as a multiplication: q = (n * magic) >> shift, exact for every sum.
    half: u32,
    magic: u64,
    shift: u32,
}

struct Taps {
    first: usize,
    weights: Vec<u32>,
}

fn taps(n_in: usize, n_out: usize) -> Vec<Taps> {
    (0..n_out)
        .map(|x| {
            let (lo, hi) = (x * n_in, (x + 1) * n_in);
            let first = lo / n_out;
            let last = (hi - 1) / n_out;
            let weights = (first..=last)
                .map(|i| {
                    let (a, b) = (i * n_out, (i + 1) * n_out);
                    (hi.min(b) - lo.max(a)) as u32
                })
                .collect();
            Taps { first, weights }
        })
        .collect()
}

/// The bits needed for `n`.
fn bits(n: u64) -> u32 {
    64 - n.leading_zeros()
}

impl AreaResize {
    pub(crate) fn new(w_in: usize, h_in: usize, w_out: usize, h_out: usize) -> AreaResize {
        let col_taps = taps(w_in, w_out);
        let kx = col_taps.iter().map(|t| t.weights.len()).max().unwrap_or(1);
        let mut cols = Vec::with_capacity(w_out * kx);
        for t in &col_taps {
            for k in 0..kx {
                match t.weights.get(k) {
                    Some(&w) => cols.push((t.first + k, w)),
                    None => cols.push((t.first, 0)),
                }
            }
        }
        // Round-up multiplicative inverse (Granlund & Montgomery): with 2^l >= d and n < 2^N,
        // m = ceil(2^(N+l) / d) gives floor(n / d) = (n * m) >> (N + l) for every such n.
        let d = (w_in * h_in) as u64;
        let n_max = 255 * d + d / 2;
        let shift = bits(n_max) + bits(d);
        let magic = (1u64 << shift).div_ceil(d);
        assert!(
            bits(n_max) + bits(magic) <= 64,
            "the resize is too large for 64-bit division"
        );
        assert!(
            255 * h_in <= usize::from(u16::MAX),
            "at most 257 input rows"
        );
        AreaResize {
            w_in,
            w_out,
            h_out,
            rows: taps(h_in, h_out),
            cols,
            kx,
            tmp: vec![0; h_out * w_in],
            half: (d / 2) as u32,
            magic,
            shift,
        }
    }

    fn divide(&self, sum: u32) -> u8 {
        ((u64::from(sum + self.half) * self.magic) >> self.shift) as u8
    }

    /// Resizes `src` (h_in x w_in) into `dst` (h_out x w_out).
    pub(crate) fn run(&mut self, src: &[u8], dst: &mut [u8]) {
        let w_in = self.w_in;
        // Rows first: contiguous, so the compiler vectorises it.
        for (t, out) in self.rows.iter().zip(self.tmp.chunks_exact_mut(w_in)) {
            out.fill(0);
            for (k, &w) in t.weights.iter().enumerate() {
                let row = &src[(t.first + k) * w_in..(t.first + k + 1) * w_in];
                let w = w as u16;
                for (o, &p) in out.iter_mut().zip(row) {
                    *o += u16::from(p) * w;
                }
            }
        }
        let kx = self.kx;
        for (row, out) in self
            .tmp
            .chunks_exact(w_in)
            .zip(dst.chunks_exact_mut(self.w_out))
        {
            for (o, taps) in out.iter_mut().zip(self.cols.chunks_exact(kx)) {
                let sum: u32 = taps.iter().map(|&(i, w)| u32::from(row[i]) * w).sum();
                *o = self.divide(sum);
            }
        }
        debug_assert_eq!(dst.len(), self.h_out * self.w_out);
    }
}

/// The ALE games gymnasium registers (`ALE/<Game>-v5`), for error messages.
fn games(py: Python<'_>) -> PyResult<Vec<String>> {
    let registry = py.import("gymnasium")?.getattr("registry")?;
    let mut games: Vec<String> = registry
        .call_method0("keys")?
        .try_iter()?
        .filter_map(|k| k.ok()?.extract::<String>().ok())
        .filter_map(|k| Some(k.strip_prefix("ALE/")?.strip_suffix("-v5")?.to_string()))
        .collect();
    games.sort();
    Ok(games)
}

/// One emulator-level outcome of an agent step.
struct Outcome {
    reward: i64,
    /// The game is over (ALE's `game_over` without truncation).
    game_over: bool,
    /// ALE's frame limit was reached.
    truncated: bool,
}

/// An ALE game with the preprocessing; see the module documentation.
pub(crate) struct AleEnv {
    id: String,
    config: AleConfig,
    env: Py<PyAny>,
    act: Py<PyAny>,
    grab: Py<PyAny>,
    lives_fn: Py<PyAny>,
    game_over_fn: Py<PyAny>,
    truncated_fn: Py<PyAny>,
    /// The agent's actions, as ALE actions.
    actions: Vec<Py<PyAny>>,
    noop: Py<PyAny>,
    /// Two numpy (height, width) uint8 arrays ALE writes its grey screen into.
    screens: [Py<PyAny>; 2],
    screen_len: usize,
    pooled: Vec<u8>,
    resize: AreaResize,
    frame: Vec<u8>,
    stack: Box<[u8]>,
    lives: i64,
    /// The last agent step ended the game (not just a life), so the next reset restarts it.
    real_done: bool,
    fire: bool,
    observation_space: Space,
    action_space: Space,
}

impl AleEnv {
    /// Plays `action` for `skip` emulator steps and pools the last two screens into `self.frame`.
    fn skip_step(&mut self, py: Python<'_>, action: &Py<PyAny>) -> PyResult<Outcome> {
        let mut outcome = Outcome {
            reward: 0,
            game_over: false,
            truncated: false,
        };
        let skip = self.config.skip as usize;
        let mut grabbed = 0usize;
        for t in 0..skip {
            for _ in 0..self.config.frameskip {
                outcome.reward += self.act.call1(py, (action,))?.extract::<i64>(py)?;
            }
            // `game_over()` counts ALE's truncation too; tell the two apart only when it happens.
            let ended = self.game_over_fn.call0(py)?.is_truthy(py)?;
            if ended {
                outcome.truncated = self.truncated_fn.call0(py)?.is_truthy(py)?;
                outcome.game_over = self
                    .game_over_fn
                    .bind(py)
                    .call((), Some(&no_truncation(py)?))?
                    .is_truthy()?;
            }
            if t + 2 >= skip || ended {
                self.grab.call1(py, (&self.screens[grabbed % 2],))?;
                grabbed += 1;
            }
            if ended {
                break;
            }
        }
        self.pool(py, grabbed)?;
        Ok(outcome)
    }

    /// The maximum of the screens grabbed this step (one or two), resized into `self.frame`.
    fn pool(&mut self, py: Python<'_>, grabbed: usize) -> PyResult<()> {
        let a = self.screens[0].bind(py);
        let va = View::get(a, false)?;
        if grabbed >= 2 {
            let b = self.screens[1].bind(py);
            let vb = View::get(b, false)?;
            for ((p, &x), &y) in self.pooled.iter_mut().zip(va.bytes()).zip(vb.bytes()) {
                *p = x.max(y);
            }
        } else {
            self.pooled.copy_from_slice(&va.bytes()[..self.screen_len]);
        }
        self.resize.run(&self.pooled, &mut self.frame);
        Ok(())
    }

    /// The reset of gymnasium's AtariEnv, then 1..=noop_max NOOP emulator steps.
    fn hard_reset(&mut self, py: Python<'_>, seed: Option<u64>) -> PyResult<()> {
        let env = self.env.bind(py);
        match seed {
            Some(seed) => {
                let kwargs = PyDict::new(py);
                kwargs.set_item("seed", seed)?;
                env.call_method(intern!(py, "reset"), (), Some(&kwargs))?;
            }
            None => {
                env.call_method0(intern!(py, "reset"))?;
            }
        }
        if self.config.noop_max > 0 {
            let noops: u64 = env
                .getattr(intern!(py, "np_random"))?
                .call_method1(
                    intern!(py, "integers"),
                    (1, u64::from(self.config.noop_max) + 1),
                )?
                .extract()?;
            for _ in 0..noops {
                for _ in 0..self.config.frameskip {
                    self.act.call1(py, (&self.noop,))?;
                }
                if self.game_over_fn.call0(py)?.is_truthy(py)? {
                    env.call_method0(intern!(py, "reset"))?;
                }
            }
        }
        self.grab.call1(py, (&self.screens[0],))?;
        self.pool(py, 1)
    }

    /// `EpisodicLifeEnv.reset`: a hard reset after a real game over (or when episodic life is off),
    /// else one NOOP agent step of the running game.
    fn life_reset(&mut self, py: Python<'_>, seed: Option<u64>) -> PyResult<()> {
        if seed.is_some() || self.real_done || !self.config.episodic_life {
            self.hard_reset(py, seed)?;
        } else {
            let noop = self.noop.clone_ref(py);
            let o = self.skip_step(py, &noop)?;
            if o.game_over || o.truncated {
                self.hard_reset(py, None)?;
            }
        }
        self.lives = self.lives_fn.call0(py)?.extract(py)?;
        self.real_done = false;
        Ok(())
    }

    /// One agent step with episodic-life bookkeeping: (raw reward, terminated, truncated).
    fn life_step(&mut self, py: Python<'_>, action: &Py<PyAny>) -> PyResult<(i64, bool, bool)> {
        let o = self.skip_step(py, action)?;
        self.real_done = o.game_over || o.truncated;
        let lives: i64 = self.lives_fn.call0(py)?.extract(py)?;
        let life_lost = self.config.episodic_life && 0 < lives && lives < self.lives;
        self.lives = lives;
        Ok((o.reward, o.game_over || life_lost, o.truncated))
    }

    fn full_reset(&mut self, py: Python<'_>, seed: Option<u64>) -> PyResult<()> {
        self.life_reset(py, seed)?;
        if self.fire {
            for index in [1, 2] {
                let action = self.actions[index].clone_ref(py);
                let (_, terminated, truncated) = self.life_step(py, &action)?;
                if terminated || truncated {
                    self.life_reset(py, None)?;
                }
            }
        }
        let n = SCREEN * SCREEN;
        for k in 0..STACK {
            self.stack[k * n..(k + 1) * n].copy_from_slice(&self.frame);
        }
        Ok(())
    }
}

/// `{"with_truncation": False}`, for `ale.game_over`.
fn no_truncation(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let kwargs = PyDict::new(py);
    kwargs.set_item(intern!(py, "with_truncation"), false)?;
    Ok(kwargs)
}

impl Env for AleEnv {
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

    fn reset(&mut self, seed: Option<u64>) -> Result<(), EnvError> {
        python::attach(|py| {
            self.full_reset(py, seed)
                .map_err(|e| python_error(py, &self.id, e))
        })
    }

    fn observation(&self) -> ObsRef<'_> {
        ObsRef::U8(&self.stack)
    }

    fn step(&mut self, action: ActionRef<'_>) -> Result<Step, EnvError> {
        let index = match action {
            ActionRef::Discrete(a) if a >= 0 && (a as usize) < self.actions.len() => a as usize,
            _ => {
                return Err(EnvError::BadAction {
                    id: self.id.clone(),
                    action: format!("{action:?}"),
                    space: Box::new(self.action_space.clone()),
                })
            }
        };
        python::attach(|py| {
            let action = self.actions[index].clone_ref(py);
            let (raw, terminated, truncated) = self
                .life_step(py, &action)
                .map_err(|e| python_error(py, &self.id, e))?;
            let n = SCREEN * SCREEN;
            self.stack.copy_within(n.., 0);
            self.stack[(STACK - 1) * n..].copy_from_slice(&self.frame);
            let reward = if self.config.clip_rewards {
                raw.signum() as f64
            } else {
                raw as f64
            };
            Ok(Step {
                reward,
                terminated,
                truncated,
                success: None,
            })
        })
    }
}

/// Builds `ale/<game>` with these options, reset as by `reset(Some(0))`.
pub(crate) fn make_ale(id: &str, game: &str, config: &AleConfig) -> Result<Box<dyn Env>, EnvError> {
    let canonical = config.id(game);
    python::ensure_started()?;
    python::attach(|py| {
        let gym = python::import(py, id, "gymnasium")?;
        let ale_py = python::import(py, id, "ale_py")?;
        let err = |e: PyErr| python_error(py, id, e);
        gym.call_method1("register_envs", (&ale_py,)).map_err(err)?;
        let gym_id = format!("ALE/{game}-v5");
        let registered = gym
            .getattr("registry")
            .and_then(|r| r.contains(&gym_id))
            .map_err(err)?;
        if !registered {
            return Err(EnvError::UnknownTask {
                id: id.into(),
                task: game.into(),
                valid: games(py).map_err(err)?,
            });
        }
        let kwargs = PyDict::new(py);
        let set = |k: &str, v: Bound<'_, PyAny>| kwargs.set_item(k, v).map_err(err);
        set("frameskip", 1u32.into_pyobject(py).unwrap().into_any())?;
        set(
            "repeat_action_probability",
            config.sticky.into_pyobject(py).unwrap().into_any(),
        )?;
        set(
            "full_action_space",
            pyo3::types::PyBool::new(py, config.full_action_space)
                .to_owned()
                .into_any(),
        )?;
        if let Some(m) = config.mode {
            set("mode", m.into_pyobject(py).unwrap().into_any())?;
        }
        if let Some(d) = config.difficulty {
            set("difficulty", d.into_pyobject(py).unwrap().into_any())?;
        }
        let made = gym.call_method("make", (&gym_id,), Some(&kwargs));
        let env = match made {
            Ok(env) => env.getattr("unwrapped").map_err(err)?,
            Err(e) => {
                // ALE answers a bad mode or difficulty with a bare RuntimeError: name the valid ones.
                if config.mode.is_some() || config.difficulty.is_some() {
                    let plain = gym.call_method1("make", (&gym_id,)).map_err(err)?;
                    let ale = plain
                        .getattr("unwrapped")
                        .and_then(|u| u.getattr("ale"))
                        .map_err(err)?;
                    let modes: Vec<i64> = ale
                        .call_method0("getAvailableModes")
                        .and_then(|m| m.extract())
                        .map_err(err)?;
                    let difficulties: Vec<i64> = ale
                        .call_method0("getAvailableDifficulties")
                        .and_then(|m| m.extract())
                        .map_err(err)?;
                    let (option, valid) = match config.mode {
                        Some(m) if !modes.contains(&m) => {
                            (format!("mode={m}"), format!("modes {modes:?}"))
                        }
                        _ => (
                            format!("difficulty={}", config.difficulty.unwrap_or(0)),
                            format!("difficulties {difficulties:?}"),
                        ),
                    };
                    return Err(EnvError::BadOption {
                        id: id.into(),
                        option,
                        reason: format!("{game} has {valid}"),
                    });
                }
                return Err(err(e));
            }
        };
        let ale = env.getattr("ale").map_err(err)?;
        let method = |name: &str| ale.getattr(name).map(Bound::unbind).map_err(err);
        let action_set: Vec<Py<PyAny>> = env
            .getattr("_action_set")
            .and_then(|s| {
                s.try_iter()?
                    .map(|a| a.map(Bound::unbind))
                    .collect::<PyResult<Vec<_>>>()
            })
            .map_err(err)?;
        let meanings: Vec<String> = env
            .call_method0("get_action_meanings")
            .and_then(|m| m.extract())
            .map_err(err)?;
        let noop = ale_py
            .getattr("Action")
            .and_then(|a| a.getattr("NOOP"))
            .map_err(err)?
            .unbind();
        let (height, width): (usize, usize) = ale
            .call_method0("getScreenDims")
            .and_then(|d| d.extract())
            .map_err(err)?;
        let np = python::import(py, id, "numpy")?;
        let screen = || {
            np.call_method1("zeros", ((height, width), "uint8"))
                .map(Bound::unbind)
                .map_err(err)
        };
        let fire = config.fire_reset && meanings.len() >= 3 && meanings[1] == "FIRE";
        let n_actions = action_set.len() as u64;
        let mut ale_env = AleEnv {
            id: canonical.clone(),
            config: config.clone(),
            act: method("act")?,
            grab: method("getScreenGrayscale")?,
            lives_fn: method("lives")?,
            game_over_fn: method("game_over")?,
            truncated_fn: method("game_truncated")?,
            env: env.unbind(),
            actions: action_set,
            noop,
            screens: [screen()?, screen()?],
            screen_len: height * width,
            pooled: vec![0; height * width],
            resize: AreaResize::new(width, height, SCREEN, SCREEN),
            frame: vec![0; SCREEN * SCREEN],
            stack: vec![0; STACK * SCREEN * SCREEN].into(),
            lives: 0,
            real_done: true,
            fire,
            observation_space: Space::Box {
                shape: vec![STACK, SCREEN, SCREEN],
                dtype: Dtype::U8,
                low: Limit::Scalar(0.0),
                high: Limit::Scalar(255.0),
            },
            action_space: Space::Discrete { n: n_actions },
        };
        ale_env.full_reset(py, Some(0)).map_err(err)?;
        Ok(Box::new(ale_env) as Box<dyn Env>)
    })
}

/// The game of `ale/<Game>`: a name of letters and digits, as in gymnasium's `ALE/<Game>-v5`.
pub(crate) fn check_game(id: &str, game: &str) -> Result<(), EnvError> {
    let ok = game.chars().next().is_some_and(|c| c.is_ascii_uppercase())
        && game.chars().all(|c| c.is_ascii_alphanumeric());
    if ok {
        Ok(())
    } else {
        Err(EnvError::UnknownTask {
            id: id.into(),
            task: game.into(),
            valid: vec![
                "a game of gymnasium's ALE/<Game>-v5 ids, e.g. SpaceInvaders, Freeway".into(),
            ],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_weights_cover_the_input() {
        for (n_in, n_out) in [(160, 84), (210, 84), (84, 84), (10, 3), (7, 7)] {
            let t = taps(n_in, n_out);
            assert_eq!(t.len(), n_out);
            for taps in &t {
                assert_eq!(taps.weights.iter().sum::<u32>() as usize, n_in);
            }
            let total: u32 = t.iter().flat_map(|t| t.weights.iter()).sum();
            assert_eq!(total as usize, n_in * n_out);
        }
    }

    #[test]
    fn the_division_is_exact() {
        let r = AreaResize::new(160, 210, 84, 84);
        let d = 160 * 210;
        for sum in 0..=255 * d {
            assert_eq!(u32::from(r.divide(sum)), (sum + d / 2) / d, "{sum}");
        }
    }

    #[test]
    fn area_resize_averages() {
        // A constant image stays constant; a 2x2 -> 1x1 resize is the rounded mean.
        let mut r = AreaResize::new(160, 210, 84, 84);
        let src = vec![77u8; 160 * 210];
        let mut dst = vec![0u8; 84 * 84];
        r.run(&src, &mut dst);
        assert!(dst.iter().all(|&v| v == 77));
        let mut r = AreaResize::new(2, 2, 1, 1);
        let mut one = [0u8];
        r.run(&[0, 1, 1, 1], &mut one);
        assert_eq!(one, [1]); // 0.75 rounds up
        r.run(&[0, 0, 1, 1], &mut one);
        assert_eq!(one, [1]); // 0.5 rounds half up
        r.run(&[0, 0, 0, 1], &mut one);
        assert_eq!(one, [0]);
    }

    #[test]
    fn options_round_trip() {
        let c =
            AleConfig::from_query("x", "mode=3&sticky=0&clip_rewards=false&frameskip=4").unwrap();
        assert_eq!(c.mode, Some(3));
        assert_eq!(c.sticky, 0.0);
        assert!(!c.clip_rewards);
        assert_eq!(c.frameskip, 4);
        assert_eq!(
            c.id("Freeway"),
            "ale/Freeway?mode=3&sticky=0&clip_rewards=false&frameskip=4"
        );
        assert_eq!(
            AleConfig::from_query("x", "").unwrap().id("Freeway"),
            "ale/Freeway"
        );
        for (q, needle) in [
            ("mode=a", "integer"),
            ("sticky=2", "probability"),
            ("skip=0", "positive"),
            ("clip_rewards=1", "true or false"),
            ("speed=2", "unknown option"),
        ] {
            let e = AleConfig::from_query("ale/Freeway", q)
                .unwrap_err()
                .to_string();
            assert!(e.contains(needle), "{q}: {e}");
        }
    }
}
