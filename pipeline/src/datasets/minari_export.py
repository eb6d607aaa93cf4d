"""`fame dataset export --format minari`: a fame run as a Minari dataset, written by Minari itself
(`minari.create_dataset_from_buffers`, then `update_dataset_from_buffer` every 100,000 steps or so; the steps
are read a batch at a time, so memory holds a batch and the episodes not yet handed over, whatever the run's
size). fame runs this with the project's Python:

    python minari_export.py RUN DATASETS_PATH DATASET_ID DATA_FORMAT TASKS PHASE

RUN is the run directory; the dataset goes to DATASETS_PATH/DATASET_ID (what `minari.load_dataset(DATASET_ID)`
opens with MINARI_DATASETS_PATH=DATASETS_PATH). TASKS is a comma-separated list of task positions or `all`;
PHASE is `train`, `warmup` or `all`. One Minari episode per stored episode: its T+1 observations (the final
one included), T actions, rewards, terminations and truncations, its reset seed, and in `options` the task
(position, index, environment id), the phase and who acted (the learner, or the warm-up candidate). Prints a
JSON progress line whenever episodes go to Minari, then one JSON line: episodes and steps written.
"""

import glob
import json
import os
import sys

import gymnasium as gym
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq


def gym_space(space: dict) -> gym.Space:
    """A fame space (manifest.json `spaces`) as the gymnasium space Minari serialises."""
    if space["kind"] == "discrete":
        return gym.spaces.Discrete(space["n"])
    dtype = {"bool": np.bool_, "u8": np.uint8, "f32": np.float32}[space["dtype"]]
    shape = tuple(space["shape"])

    def bound(v, default):
        if isinstance(v, list):
            return np.array([float(x) for x in v], dtype=np.float64).reshape(shape)
        return np.full(shape, float(v) if v is not None else default)

    if dtype == np.bool_:
        # gymnasium has no boolean Box: MultiBinary holds 0/1 values of this shape.
        return gym.spaces.MultiBinary(list(shape))
    low, high = bound(space.get("low"), -np.inf), bound(space.get("high"), np.inf)
    return gym.spaces.Box(low=low.astype(dtype), high=high.astype(dtype), shape=shape, dtype=dtype)


def values(column: pa.ChunkedArray, space: dict, n: int) -> np.ndarray:
    """A stored observation or action column as an array of `n` values of the space."""
    if space["kind"] == "discrete":
        return np.asarray(column.to_numpy(), dtype=np.int64)
    shape = tuple(space["shape"])
    combined = column.combine_chunks()
    if pa.types.is_fixed_size_binary(combined.type):
        flat = np.frombuffer(combined.buffers()[1], dtype=np.uint8)[combined.offset * combined.type.byte_width :]
        flat = flat[: n * combined.type.byte_width]
        return flat.reshape((n,) + shape).astype(np.int8 if space["dtype"] == "bool" else np.uint8)
    flat = combined.flatten().to_numpy(zero_copy_only=False)
    return np.asarray(flat, dtype=np.float32).reshape((n,) + shape)


# Episodes handed to Minari at once: about this many steps (bounded memory whatever the run's size);
# FAME_MINARI_FLUSH_STEPS overrides it, and a step batch is at most as long (the tests make many of both).
FLUSH_STEPS = int(os.environ.get("FAME_MINARI_FLUSH_STEPS", "100000"))


def main() -> None:
    run, root, dataset_id, data_format, tasks, phase = sys.argv[1:7]
    os.environ["MINARI_DATASETS_PATH"] = root
    import minari
    from minari.data_collector.episode_buffer import EpisodeBuffer

    manifest = json.load(open(os.path.join(run, "manifest.json")))
    spaces = manifest["spaces"]
    positions = [t["position"] for t in manifest["sequence"]]
    if tasks != "all":
        positions = [int(k) for k in tasks.split(",")]
    dataset = None
    episodes = steps_total = 0
    buffers: list = []
    buffered = 0

    def hand_over() -> None:
        """Gives the finished episodes to Minari (the dataset is made with the first ones)."""
        nonlocal dataset, buffers, buffered
        if not buffers:
            return
        if dataset is None:
            dataset = minari.create_dataset_from_buffers(
                dataset_id,
                buffers,
                observation_space=gym_space(spaces["observation"]),
                action_space=gym_space(spaces["action"]),
                algorithm_name=f"fame {manifest['method']}",
                description=(
                    f"fame run {manifest['run_id']}: method {manifest['method']}, seed {manifest['seed']}, tasks "
                    + ", ".join(t["name"] for t in manifest["sequence"])
                    + " (fame environment ids; MinAtar is fame's native implementation of the minatar package's rules)"
                ),
                data_format=data_format,
            )
        else:
            dataset.update_dataset_from_buffer(buffers)
        buffers, buffered = [], 0
        # For fame's progress bar (a line of its own; the summary is the last line).
        print(json.dumps({"progress": {"episodes": episodes, "steps": steps_total}}), flush=True)

    for k in positions:
        task = manifest["sequence"][k]
        step_parts = sorted(glob.glob(os.path.join(run, "steps", f"task={k:02}", "*.parquet")))
        episode_parts = sorted(glob.glob(os.path.join(run, "episodes", f"task={k:02}", "*.parquet")))
        if not step_parts:
            continue
        # The task's episodes (one row each) are read whole; its steps a batch at a time.
        eps = pa.concat_tables([pq.read_table(p) for p in episode_parts])
        if phase != "all":
            eps = eps.filter(pc.equal(eps.column("phase"), phase))
        eps = eps.sort_by([("episode_index", "ascending")])
        order = [int(e) for e in eps.column("episode_index").to_numpy()]
        row_of = {e: i for i, e in enumerate(order)}
        lengths = eps.column("length").to_numpy()
        finals = values(eps.column("final_observation"), spaces["observation"], eps.num_rows)
        seeds = eps.column("reset_seed").to_pylist()
        phases, learners = eps.column("phase").to_pylist(), eps.column("learner").to_pylist()
        # Steps of episodes not finished yet (a vectorised run interleaves its environments' episodes), and
        # finished ones waiting for an earlier episode: they go to Minari in episode order.
        open_steps: dict[int, list] = {}
        done: dict[int, dict] = {}
        next_row = 0
        for part in step_parts:
            for batch in pq.ParquetFile(part).iter_batches(batch_size=min(65_536, FLUSH_STEPS)):
                t = pa.Table.from_batches([batch])
                if phase != "all":
                    t = t.filter(pc.equal(t.column("phase"), phase))
                n = t.num_rows
                if n == 0:
                    continue
                obs = values(t.column("observation"), spaces["observation"], n)
                act = values(t.column("action"), spaces["action"], n)
                rewards = t.column("reward").to_numpy()
                term = t.column("terminated").to_numpy(zero_copy_only=False)
                trunc = t.column("truncated").to_numpy(zero_copy_only=False)
                index = t.column("episode_index").to_numpy()
                # Each episode's rows, in frame order (steps are written as they happen).
                perm = np.argsort(index, kind="stable")
                starts = np.flatnonzero(np.r_[True, index[perm][1:] != index[perm][:-1]])
                for a, b in zip(starts, np.r_[starts[1:], n]):
                    rows, e = perm[a:b], index[perm[a]]
                    open_steps.setdefault(int(e), []).append((obs[rows], act[rows], rewards[rows], term[rows], trunc[rows]))
                    if sum(len(c[2]) for c in open_steps[int(e)]) == lengths[row_of[int(e)]]:
                        chunks = open_steps.pop(int(e))
                        done[int(e)] = {name: np.concatenate([c[j] for c in chunks]) for j, name in enumerate(["obs", "act", "rew", "term", "trunc"])}
                while next_row < len(order) and order[next_row] in done:
                    e, i = order[next_row], next_row
                    d = done.pop(e)
                    buffers.append(
                        EpisodeBuffer(
                            id=episodes,
                            seed=seeds[i],
                            options={
                                "fame_episode_index": e,
                                "task_position": k,
                                "task_index": task["task_index"],
                                "task_name": task["name"],
                                "phase": phases[i],
                                "learner": learners[i],
                            },
                            observations=np.concatenate([d["obs"], finals[i : i + 1]]),
                            actions=d["act"],
                            rewards=list(d["rew"].astype(np.float64)),
                            terminations=list(d["term"]),
                            truncations=list(d["trunc"]),
                        )
                    )
                    episodes += 1
                    steps_total += len(d["rew"])
                    buffered += len(d["rew"])
                    next_row += 1
                    if buffered >= FLUSH_STEPS:
                        hand_over()
        if open_steps or next_row != len(order):
            raise SystemExit(f"task {k}: steps of episodes {sorted(open_steps)[:5]} do not add up to their episodes' lengths")
    hand_over()
    print(json.dumps({"episodes": episodes, "steps": steps_total}))


if __name__ == "__main__":
    main()
