//! The gymnasium bridge against the project's Python environment: gymnasium's CartPole, Meta-World's
//! reach, ALE's Freeway and SpaceInvaders (the last two frame for frame against the Python pipeline in
//! `envs/bench/ale_reference.py`), and the errors.
//!
//! They need `$FAME_PYTHON` or `<workspace>/.venv` (made by `scripts/setup.sh`); without it they fail
//! with the bridge's message saying so.
#![cfg(feature = "embed")]

use std::process::Command;

use fame_envs::gym::python::python_path;
use fame_envs::{make, ActionRef, Bound, Dtype, Env, EnvError, ObsRef, Space, Step};

fn made(id: &str) -> Box<dyn Env> {
    make(id).unwrap_or_else(|e| panic!("cannot make {id}: {e}"))
}

fn f32_obs(env: &dyn Env) -> Vec<f32> {
    match env.observation() {
        ObsRef::F32(o) => o.to_vec(),
        ObsRef::U8(_) => panic!("{}: expected f32 observations", env.id()),
    }
}

fn u8_obs(env: &dyn Env) -> Vec<u8> {
    match env.observation() {
        ObsRef::U8(o) => o.to_vec(),
        ObsRef::F32(_) => panic!("{}: expected byte observations", env.id()),
    }
}

/// Runs a Python snippet in the project's environment and returns its stdout.
fn python(args: &[&str]) -> Vec<u8> {
    let python = python_path();
    let out = Command::new(&python)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}; run scripts/setup.sh", python.display()));
    assert!(
        out.status.success(),
        "{} {:?} failed: {}",
        python.display(),
        &args[..1],
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

/// The balancing heuristic: push towards where the pole falls.
fn balance(obs: &[f32]) -> i64 {
    i64::from(obs[2] + obs[3] > 0.0)
}

#[test]
fn cartpole_spaces_seeds_and_time_limits() {
    let mut env = made("gym/CartPole-v1");
    assert_eq!(env.id(), "gym/CartPole-v1");
    let Space::Box {
        shape, dtype, high, ..
    } = env.observation_space().clone()
    else {
        panic!("CartPole observes a box")
    };
    assert_eq!((shape, dtype), (vec![4], Dtype::F32));
    let Bound::PerElement(high) = high else {
        panic!("per-element limits")
    };
    assert_eq!(high[0], 4.8);
    assert_eq!(high[1], f32::INFINITY);
    assert_eq!(env.action_space(), &Space::Discrete { n: 2 });
    assert_eq!(env.max_episode_steps(), Some(500));

    // The same seed replays; the trajectory is gymnasium's own, to the bit.
    let play = |env: &mut Box<dyn Env>, seed| {
        env.reset(Some(seed)).unwrap();
        let mut obs = vec![f32_obs(env.as_ref())];
        for t in 0..20 {
            env.step(ActionRef::Discrete(t % 2)).unwrap();
            obs.push(f32_obs(env.as_ref()));
        }
        obs
    };
    let first = play(&mut env, 7);
    assert_eq!(play(&mut env, 7), first);
    assert_eq!(play(&mut made("gym/CartPole-v1"), 7), first);
    assert_ne!(play(&mut env, 8)[0], first[0]);
    let script =
        "import gymnasium as gym, json; e = gym.make('CartPole-v1'); o, _ = e.reset(seed=7); \
                  out = [o.tolist()]\nfor t in range(20): out.append(e.step(t % 2)[0].tolist())\n\
                  print(json.dumps(out))";
    let reference: Vec<Vec<f64>> = serde_json::from_slice(&python(&["-c", script])).unwrap();
    let reference: Vec<Vec<f32>> = reference
        .into_iter()
        .map(|o| o.into_iter().map(|v| v as f32).collect())
        .collect();
    assert_eq!(first, reference);

    // Our limit, then gymnasium's own (a keyword argument of gymnasium.make).
    for (id, limit) in [
        ("gym/CartPole-v1?max_steps=40", 40),
        ("gym/CartPole-v1?max_episode_steps=30", 30),
    ] {
        let mut env = made(id);
        assert_eq!(env.max_episode_steps(), Some(limit), "{id}");
        let mut steps = 0;
        loop {
            let step = env
                .step(ActionRef::Discrete(balance(&f32_obs(env.as_ref()))))
                .unwrap();
            steps += 1;
            assert!(!step.terminated, "{id}: the heuristic keeps the pole up");
            if step.truncated {
                break;
            }
        }
        assert_eq!(steps, limit, "{id}");
    }
    let mut limited = made("gym/CartPole-v1?max_steps=3");
    for _ in 0..3 {
        limited.step(ActionRef::Discrete(0)).unwrap();
    }
    let err = limited.step(ActionRef::Discrete(0)).unwrap_err();
    assert!(
        matches!(err, EnvError::EpisodeOver { max_steps: 3, .. }),
        "{err}"
    );

    for action in [
        ActionRef::Discrete(2),
        ActionRef::Discrete(-1),
        ActionRef::Continuous(&[0.0]),
    ] {
        let err = env.step(action).unwrap_err().to_string();
        assert!(err.contains("Discrete(2)"), "{err}");
    }
}

#[test]
fn metaworld_reach() {
    let mut env = made("metaworld/reach");
    assert_eq!(env.id(), "metaworld/reach");
    let Space::Box { shape, dtype, .. } = env.observation_space() else {
        panic!("Meta-World observes a box")
    };
    assert_eq!((shape.as_slice(), *dtype), ([39].as_slice(), Dtype::F32));
    assert_eq!(
        env.action_space(),
        &Space::Box {
            shape: vec![4],
            dtype: Dtype::F32,
            low: Bound::Scalar(-1.0),
            high: Bound::Scalar(1.0)
        }
    );
    assert_eq!(env.max_episode_steps(), Some(200));
    let first = f32_obs(env.as_ref());
    assert_eq!(first.len(), 39);
    assert!(first[36..].iter().all(|&g| g == 0.0), "the goal is hidden");

    // The first observation is Meta-World's own for seed 0, converted to f32.
    let script = "import json, metaworld; e = metaworld.ALL_V3_ENVIRONMENTS_GOAL_HIDDEN\
                  ['reach-v3-goal-hidden'](seed=0); print(json.dumps(e.reset()[0].tolist()))";
    let reference: Vec<f64> = serde_json::from_slice(&python(&["-c", script])).unwrap();
    assert_eq!(
        first,
        reference.iter().map(|&v| v as f32).collect::<Vec<_>>()
    );

    // 200 steps, success reported on each, truncated on the 200th only; then no more steps.
    let action = [0.3f32, -0.2, 0.1, 0.0];
    let mut steps: Vec<Step> = Vec::new();
    for _ in 0..200 {
        steps.push(env.step(ActionRef::Continuous(&action)).unwrap());
    }
    assert!(steps.iter().all(|s| s.success.is_some() && !s.terminated));
    assert!(steps[..199].iter().all(|s| !s.truncated) && steps[199].truncated);
    let err = env
        .step(ActionRef::Continuous(&action))
        .unwrap_err()
        .to_string();
    assert!(err.contains("truncated at 200 steps"), "{err}");

    // Seeds: a reset with the same seed gives the same episode; another seed another goal.
    env.reset(Some(0)).unwrap();
    assert_eq!(f32_obs(env.as_ref()), first);
    let again = env.step(ActionRef::Continuous(&action)).unwrap();
    assert_eq!(again, steps[0]);
    env.reset(None).unwrap();
    assert_eq!(f32_obs(env.as_ref()), first, "reset(None) keeps the goal");
    env.reset(Some(1)).unwrap();
    let seed1 = f32_obs(env.as_ref());
    assert_ne!(seed1, first);
    env.reset(Some(0)).unwrap();
    assert_eq!(f32_obs(env.as_ref()), first);
    let mut fixed = made("metaworld/reach?goal_seed=1");
    assert_eq!(fixed.id(), "metaworld/reach?goal_seed=1");
    assert_eq!(f32_obs(fixed.as_ref()), seed1);
    fixed.reset(Some(5)).unwrap();
    assert_eq!(f32_obs(fixed.as_ref()), seed1, "goal_seed fixes the goal");

    // The paper's v2 name and the v3 name are the same task.
    for name in ["metaworld/reach-v2", "metaworld/reach-v3"] {
        let twin = made(name);
        assert_eq!(twin.id(), "metaworld/reach");
        assert_eq!(f32_obs(twin.as_ref()), first);
    }
    assert_eq!(
        made("metaworld/reach?max_steps=50").max_episode_steps(),
        Some(50)
    );

    for action in [ActionRef::Continuous(&[0.0; 3]), ActionRef::Discrete(0)] {
        let err = env.step(action).unwrap_err().to_string();
        assert!(err.contains("Box(shape [4]"), "{err}");
    }
}

#[test]
fn metaworld_names_and_errors() {
    use fame_envs::gym::metaworld::{task, PAPER_V2_TO_V3, TASKS};
    for (v2, v3) in PAPER_V2_TO_V3 {
        let base = v3.strip_suffix("-v3").unwrap();
        assert_eq!(task(v2), Some(base));
        assert_eq!(task(v3), Some(base));
        assert!(TASKS.contains(&base));
    }
    let every_paper_task = ["metaworld-1", "metaworld-2", "metaworld-3", "cw10"]
        .iter()
        .flat_map(|s| fame_envs::sequence(s).unwrap());
    for id in every_paper_task {
        let v2 = format!("{}-v2", id.strip_prefix("metaworld/").unwrap());
        assert!(
            PAPER_V2_TO_V3.iter().any(|(p, _)| *p == v2),
            "{v2} is mapped"
        );
    }
    // metaworld's own list of v3 tasks is ours.
    let script = "import json, metaworld; print(json.dumps(sorted(metaworld.ALL_V3_ENVIRONMENTS)))";
    let theirs: Vec<String> = serde_json::from_slice(&python(&["-c", script])).unwrap();
    let mut ours: Vec<String> = TASKS.iter().map(|t| format!("{t}-v3")).collect();
    ours.sort();
    assert_eq!(ours, theirs);

    let err = make("metaworld/fly-v2").err().unwrap().to_string();
    assert!(
        err.contains("unknown task `fly-v2`") && err.contains("button-press (or button-press-v2"),
        "{err}"
    );
    for (id, needle) in [
        ("metaworld/reach?max_steps=501", "end at 500"),
        ("metaworld/reach?goal_seed=-1", "non-negative"),
        ("metaworld/reach?goal_seed=4294967296", "below 2^32"),
        ("metaworld/reach?colour=red", "goal_seed"),
    ] {
        let err = make(id).err().unwrap().to_string();
        assert!(err.contains(needle), "{id}: {err}");
    }
}

/// One record of `ale_reference.py trace`.
struct Record<'a> {
    kind: u8,
    reward: f64,
    terminated: bool,
    truncated: bool,
    lives: i16,
    soft: bool,
    frame: &'a [u8],
}

const FRAME: usize = 84 * 84;

fn ale_trace(config: &str) -> Vec<u8> {
    let script = std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into())).join("bench/ale_reference.py");
    python(&[script.to_str().unwrap(), "trace", config])
}

fn records(trace: &[u8]) -> (&[u8], Vec<Record<'_>>) {
    let (stack, rest) = trace.split_at(4 * FRAME);
    let records = rest
        .chunks_exact(14 + FRAME)
        .map(|r| Record {
            kind: r[0],
            reward: f64::from_le_bytes(r[1..9].try_into().unwrap()),
            terminated: r[9] != 0,
            truncated: r[10] != 0,
            lives: i16::from_le_bytes([r[11], r[12]]),
            soft: r[13] != 0,
            frame: &r[14..],
        })
        .collect();
    (stack, records)
}

/// Plays `id` natively with the reference's actions and compares every record; returns the records'
/// (lives, soft reset) history for further checks.
fn compare_with_reference(id: &str, config: &str, steps: usize) -> Vec<(i16, bool)> {
    let trace = ale_trace(&format!("{{{config}, \"steps\": {steps}}}"));
    let (stack, records) = records(&trace);
    let mut env = made(id);
    let n = match env.action_space() {
        Space::Discrete { n } => *n as usize,
        _ => unreachable!(),
    };
    let newest = |env: &dyn Env| u8_obs(env)[3 * FRAME..].to_vec();
    assert!(
        u8_obs(env.as_ref()) == stack,
        "{id}: the first stack differs"
    );
    let mut records = records.iter();
    let mut history = Vec::new();
    let first = records.next().unwrap();
    assert_eq!(first.kind, 0);
    for t in 0..steps {
        let a = (t * 7 + t / 3) % n;
        let step = env.step(ActionRef::Discrete(a as i64)).unwrap();
        let r = records.next().unwrap();
        assert_eq!(r.kind, 1);
        assert_eq!(
            (step.reward, step.terminated, step.truncated),
            (r.reward, r.terminated, r.truncated),
            "{id}: step {t}"
        );
        assert!(
            newest(env.as_ref()) == r.frame,
            "{id}: the frame after step {t} differs"
        );
        history.push((r.lives, r.soft));
        if step.terminated || step.truncated {
            env.reset(None).unwrap();
            let r = records.next().unwrap();
            assert_eq!(r.kind, 0);
            assert!(
                newest(env.as_ref()) == r.frame,
                "{id}: the frame after the reset at {t} differs"
            );
            history.push((r.lives, r.soft));
        }
    }
    history
}

#[test]
fn ale_freeway_modes_match_the_python_pipeline() {
    let env = made("ale/Freeway");
    assert_eq!(
        env.observation_space(),
        &Space::Box {
            shape: vec![4, 84, 84],
            dtype: Dtype::U8,
            low: Bound::Scalar(0.0),
            high: Bound::Scalar(255.0)
        }
    );
    assert_eq!(env.action_space(), &Space::Discrete { n: 3 });
    compare_with_reference("ale/Freeway?mode=0", r#""game": "Freeway", "mode": 0"#, 250);
    compare_with_reference("ale/Freeway?mode=3", r#""game": "Freeway", "mode": 3"#, 250);

    // The mode changes the game: the same actions give other frames.
    let (mut zero, mut three) = (made("ale/Freeway?mode=0"), made("ale/Freeway?mode=3"));
    let mut differ = false;
    for _ in 0..100 {
        zero.step(ActionRef::Discrete(1)).unwrap();
        three.step(ActionRef::Discrete(1)).unwrap();
        differ |= zero.observation() != three.observation();
    }
    assert!(differ, "mode 3 plays differently from mode 0");
    let err = make("ale/Freeway?mode=9").err().unwrap().to_string();
    assert!(
        err.contains("mode=9") && err.contains("[0, 1, 2, 3, 4, 5, 6, 7]"),
        "{err}"
    );
}

#[test]
fn ale_spaceinvaders_episodic_life_fire_reset_and_clipping() {
    // Raw rewards, so the comparison also covers the score; lives are lost and the game continues.
    let history = compare_with_reference(
        "ale/SpaceInvaders?clip_rewards=false",
        r#""game": "SpaceInvaders", "clip_rewards": false"#,
        900,
    );
    let soft_resets = history
        .iter()
        .filter(|(lives, soft)| *soft && *lives > 0)
        .count();
    assert!(
        soft_resets >= 1,
        "a life was lost and the game went on: {history:?}"
    );

    // Clipping changes rewards only: the sign of the raw reward, same frames.
    let mut raw = made("ale/SpaceInvaders?mode=2&clip_rewards=false");
    let mut clipped = made("ale/SpaceInvaders?mode=2");
    assert_eq!(clipped.id(), "ale/SpaceInvaders?mode=2");
    let sign = |r: f64| {
        if r > 0.0 {
            1.0
        } else if r < 0.0 {
            -1.0
        } else {
            0.0
        }
    };
    let mut big = false;
    for t in 0..300 {
        let a = ActionRef::Discrete((t % 6) as i64);
        let before = u8_obs(clipped.as_ref());
        let (r, c) = (raw.step(a).unwrap(), clipped.step(a).unwrap());
        assert_eq!(c.reward, sign(r.reward), "step {t}");
        assert_eq!((c.terminated, c.truncated), (r.terminated, r.truncated));
        assert_eq!(raw.observation(), clipped.observation());
        // The frame stack moves by one frame per step.
        assert_eq!(u8_obs(clipped.as_ref())[..3 * FRAME], before[FRAME..]);
        big |= r.reward > 1.0;
        if r.terminated || r.truncated {
            raw.reset(None).unwrap();
            clipped.reset(None).unwrap();
        }
    }
    assert!(big, "SpaceInvaders scores more than 1 for some invaders");

    // Seeds replay.
    let mut env = made("ale/SpaceInvaders?mode=1");
    env.reset(Some(5)).unwrap();
    let a = u8_obs(env.as_ref());
    let s1 = env.step(ActionRef::Discrete(1)).unwrap();
    let a1 = u8_obs(env.as_ref());
    env.reset(Some(5)).unwrap();
    assert_eq!(u8_obs(env.as_ref()), a);
    assert_eq!(env.step(ActionRef::Discrete(1)).unwrap(), s1);
    assert_eq!(u8_obs(env.as_ref()), a1);
}

#[test]
fn python_errors_name_the_package_or_the_exception() {
    let err = make("gym/nonexistent_module:Foo-v0").err().unwrap();
    assert!(
        matches!(&err, EnvError::MissingPackage { package, .. } if package == "nonexistent_module"),
        "{err}"
    );
    let text = err.to_string();
    assert!(
        text.contains("`nonexistent_module`") && text.contains("scripts/setup.sh"),
        "{text}"
    );
    let err = make("gym/NoSuchEnv-v0").err().unwrap();
    assert!(matches!(err, EnvError::Python { .. }), "{err}");
    assert!(err.to_string().contains("NoSuchEnv"), "{err}");
    let err = make("gym/CartPole-v1?no_such_kwarg=3")
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("no_such_kwarg"), "{err}");
    let err = make("gym/Blackjack-v1").err().unwrap().to_string();
    assert!(
        err.contains("observation space fame cannot represent: Tuple("),
        "{err}"
    );
    let err = make("ale/NoSuchGame").err().unwrap().to_string();
    assert!(
        err.contains("unknown task `NoSuchGame`") && err.contains("SpaceInvaders"),
        "{err}"
    );
}

#[test]
fn gym_options_are_typed() {
    // A float, a bool and an int reach gymnasium.make as such (CartPole rejects none of them).
    let env = made("gym/CartPole-v1?sutton_barto_reward=true&max_episode_steps=77");
    assert_eq!(
        env.id(),
        "gym/CartPole-v1?sutton_barto_reward=true&max_episode_steps=77"
    );
    assert_eq!(env.max_episode_steps(), Some(77));
    // A discrete observation is one f32 holding the index.
    let mut lake = made("gym/FrozenLake-v1?is_slippery=false");
    assert_eq!(lake.observation_space(), &Space::Discrete { n: 16 });
    assert_eq!(lake.observation(), ObsRef::F32(&[0.0]));
    lake.step(ActionRef::Discrete(2)).unwrap(); // right
    assert_eq!(lake.observation(), ObsRef::F32(&[1.0]));
    let env = made("gym/MountainCarContinuous-v0?goal_velocity=0.5");
    assert_eq!(env.id(), "gym/MountainCarContinuous-v0?goal_velocity=0.5");
    assert!(matches!(env.action_space(), Space::Box { shape, .. } if shape == &[1]));
}

#[test]
fn environments_move_between_threads() {
    // Made on one thread, stepped on others (Env is Send), while other tests use Python too.
    let mut envs: Vec<Box<dyn Env>> = std::thread::spawn(|| {
        vec![
            made("metaworld/reach-v2"),
            made("ale/Freeway"),
            made("gym/CartPole-v1"),
        ]
    })
    .join()
    .unwrap();
    for round in 0..3 {
        envs = std::thread::spawn(move || {
            for env in envs.iter_mut() {
                for _ in 0..20 {
                    let action = match env.action_space() {
                        Space::Discrete { .. } => ActionRef::Discrete(round % 2),
                        Space::Box { .. } => ActionRef::Continuous(&[0.1, 0.2, 0.3, 0.0]),
                    };
                    let step = env.step(action).unwrap();
                    if step.terminated || step.truncated {
                        env.reset(None).unwrap();
                    }
                }
                env.reset(Some(round as u64)).unwrap();
            }
            envs
        })
        .join()
        .unwrap();
    }
}

#[test]
fn metaworld_goals_do_not_depend_on_other_threads() {
    // Meta-World draws goals from numpy's global generator; concurrent constructions must not mix.
    let sequential: Vec<Vec<f32>> = (1..=3)
        .map(|g| f32_obs(made(&format!("metaworld/reach?goal_seed={g}")).as_ref()))
        .collect();
    for _ in 0..2 {
        let concurrent: Vec<Vec<f32>> = (1..=3)
            .map(|g| {
                std::thread::spawn(move || {
                    f32_obs(made(&format!("metaworld/reach?goal_seed={g}")).as_ref())
                })
            })
            .collect::<Vec<_>>()
            .into_iter()
            .map(|t| t.join().unwrap())
            .collect();
        assert_eq!(concurrent, sequential);
    }
}
