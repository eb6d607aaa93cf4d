"""`fame dataset import minari`: a Minari dataset as plain Parquet files fame turns into a run directory.
fame runs this with the project's Python:

    python minari_import.py DATASET_ID DATASETS_PATH OUT

DATASETS_PATH is the `MINARI_DATASETS_PATH` root (`-`: Minari's own default). Writes into OUT:
- `info.json`: the spaces in fame's form, the tasks in order (from the episodes' `options` when fame
  exported the dataset, else one task named by the dataset's environment id) and the source;
- `steps-NNNNN.parquet` and `episodes-NNNNN.parquet`, episodes in Minari's order, a chunk of about 100,000
  steps each (bounded memory): per step the episode, observation (bytes or float32 values), action, reward,
  termination and truncation; per episode its task position, phase, learner, reset seed and final observation.
Prints one JSON line: episodes and steps read.
"""

import json
import os
import sys

import gymnasium as gym
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

# Steps per chunk (whole episodes); FAME_MINARI_CHUNK_STEPS overrides it (the tests make many chunks).
CHUNK_STEPS = int(os.environ.get("FAME_MINARI_CHUNK_STEPS", "100000"))


def bounds(values: np.ndarray):
    """A box bound as fame stores it: one number when all agree, else the list, an infinite element as the
    string "inf" or "-inf" (JSON has no infinite number); None when no element is bounded."""
    flat = np.asarray(values, dtype=np.float64).ravel()
    if np.all(np.isinf(flat)):
        return None

    def number(v: float):
        return "inf" if v == np.inf else "-inf" if v == -np.inf else float(v)

    return number(flat[0]) if np.all(flat == flat[0]) else [number(v) for v in flat]


def fame_space(space: gym.Space) -> dict:
    """A gymnasium space as a fame space (manifest.json `spaces`); what fame cannot store is an error."""
    if isinstance(space, gym.spaces.Discrete):
        if int(space.start) != 0:
            raise SystemExit(f"a Discrete space starting at {space.start}: fame's discrete actions start at 0")
        return {"kind": "discrete", "n": int(space.n)}
    if isinstance(space, gym.spaces.MultiBinary):
        return {"kind": "box", "shape": [int(d) for d in np.atleast_1d(space.n)], "dtype": "bool", "low": 0.0, "high": 1.0}
    if isinstance(space, gym.spaces.Box):
        if space.dtype == np.uint8:
            dtype = "u8"
        elif np.issubdtype(space.dtype, np.floating):
            dtype = "f32"
        else:
            raise SystemExit(f"a Box of {space.dtype}: fame stores boxes of uint8, bool or float32 values")
        return {"kind": "box", "shape": [int(d) for d in space.shape], "dtype": dtype, "low": bounds(space.low), "high": bounds(space.high)}
    raise SystemExit(f"a {type(space).__name__} space: fame stores Discrete, Box and MultiBinary spaces")


def column(values: np.ndarray, space: dict, n: int) -> pa.Array:
    """`n` values of a space as the column fame reads: int64 actions, fixed-size bytes, or float32 lists."""
    if space["kind"] == "discrete":
        return pa.array(np.asarray(values, dtype=np.int64).reshape(n))
    width = int(np.prod(space["shape"]))
    if space["dtype"] in ("bool", "u8"):
        flat = np.ascontiguousarray(np.asarray(values).reshape(n, width).astype(np.uint8))
        return pa.FixedSizeBinaryArray.from_buffers(pa.binary(width), n, [None, pa.py_buffer(flat.tobytes())])
    flat = np.asarray(values, dtype=np.float32).reshape(n * width)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat, type=pa.float32()), width)


def main() -> None:
    dataset_id, root, out = sys.argv[1:4]
    if root != "-":
        os.environ["MINARI_DATASETS_PATH"] = root
    import minari

    dataset = minari.load_dataset(dataset_id)
    spaces = {"observation": fame_space(dataset.observation_space), "action": fame_space(dataset.action_space)}
    env_id = dataset.spec.env_spec.id if dataset.spec.env_spec is not None else None
    ids = list(dataset.episode_indices)
    metadata = {m["id"]: m for m in dataset.storage.get_episode_metadata(ids)}
    tasks: dict[int, dict] = {}
    steps_total = chunk = 0
    pending: list = []

    def flush() -> None:
        nonlocal chunk, pending
        if not pending:
            return
        step_cols = {k: [] for k in ("episode", "observation", "action", "reward", "terminated", "truncated")}
        ep_rows = {k: [] for k in ("episode", "task_position", "phase", "learner", "reset_seed", "final_observation")}
        for e, meta, opts in pending:
            t = len(e.rewards)
            step_cols["episode"].append(np.full(t, e.id, dtype=np.uint64))
            step_cols["observation"].append(column(e.observations[:t], spaces["observation"], t))
            step_cols["action"].append(column(e.actions, spaces["action"], t))
            step_cols["reward"].append(np.asarray(e.rewards, dtype=np.float32))
            step_cols["terminated"].append(np.asarray(e.terminations, dtype=bool))
            step_cols["truncated"].append(np.asarray(e.truncations, dtype=bool))
            ep_rows["episode"].append(e.id)
            ep_rows["task_position"].append(int(opts.get("task_position", 0)))
            ep_rows["phase"].append(str(opts.get("phase", "train")))
            ep_rows["learner"].append(str(opts.get("learner", "fast")))
            ep_rows["reset_seed"].append(meta.get("seed"))
            ep_rows["final_observation"].append(column(e.observations[t : t + 1], spaces["observation"], 1))
        steps = pa.table({
            "episode": pa.array(np.concatenate(step_cols["episode"])),
            "observation": pa.concat_arrays(step_cols["observation"]),
            "action": pa.concat_arrays(step_cols["action"]),
            "reward": pa.array(np.concatenate(step_cols["reward"])),
            "terminated": pa.array(np.concatenate(step_cols["terminated"])),
            "truncated": pa.array(np.concatenate(step_cols["truncated"])),
        })
        episodes = pa.table({
            "episode": pa.array(ep_rows["episode"], type=pa.uint64()),
            "task_position": pa.array(ep_rows["task_position"], type=pa.uint16()),
            "phase": pa.array(ep_rows["phase"]),
            "learner": pa.array(ep_rows["learner"]),
            "reset_seed": pa.array(ep_rows["reset_seed"], type=pa.uint64()),
            "final_observation": pa.concat_arrays(ep_rows["final_observation"]),
        })
        pq.write_table(steps, os.path.join(out, f"steps-{chunk:05}.parquet"))
        pq.write_table(episodes, os.path.join(out, f"episodes-{chunk:05}.parquet"))
        chunk += 1
        pending = []

    in_chunk = 0
    for e in dataset.iterate_episodes(ids):
        meta = metadata.get(e.id, {})
        opts = meta.get("options") or {}
        position = int(opts.get("task_position", 0))
        name = opts.get("task_name") or (f"gym/{env_id}" if env_id else f"minari/{dataset_id}")
        task = tasks.setdefault(position, {"position": position, "name": name, "task_index": int(opts.get("task_index", 0))})
        if task["name"] != name:
            raise SystemExit(f"episode {e.id}: task position {position} is `{name}`, earlier episodes say `{task['name']}`")
        # Its arrays agree on its length (with the final observation one more), and with its metadata's.
        t = len(e.rewards)
        lengths = {"actions": len(e.actions), "terminations": len(e.terminations), "truncations": len(e.truncations)}
        for field, n in lengths.items():
            if n != t:
                raise SystemExit(f"episode {e.id}: {n} {field} for {t} rewards")
        if len(e.observations) != t + 1:
            raise SystemExit(f"episode {e.id}: {len(e.observations)} observations for {t} steps (Minari keeps {t + 1}: the final one too)")
        if "total_steps" in meta and int(meta["total_steps"]) != t:
            raise SystemExit(f"episode {e.id}: {t} steps, where its metadata says total_steps {meta['total_steps']}")
        if t == 0:
            raise SystemExit(f"episode {e.id}: no steps")
        pending.append((e, meta, opts))
        steps_total += len(e.rewards)
        in_chunk += len(e.rewards)
        if in_chunk >= CHUNK_STEPS:
            flush()
            in_chunk = 0
    flush()
    if sorted(tasks) != list(range(len(tasks))):
        raise SystemExit(f"the episodes' task positions {sorted(tasks)} are not 0..{len(tasks) - 1}")
    info = {"spaces": spaces, "tasks": [tasks[k] for k in sorted(tasks)], "dataset_id": dataset_id, "env_id": env_id,
            "minari_version": minari.__version__}
    with open(os.path.join(out, "info.json"), "w") as f:
        json.dump(info, f)
    print(json.dumps({"episodes": len(ids), "steps": steps_total}))


if __name__ == "__main__":
    main()
