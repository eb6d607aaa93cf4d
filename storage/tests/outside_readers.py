"""Outside readers check a fame run directory against the facts the Rust test wrote (expected.json).

pyarrow, polars and DuckDB read `steps` and `episodes` with the documented types and values; the Python `mcap`
reader (with mcap-ros2-support) and `rosbags` read the MCAP bag. Exits non-zero with a message on any mismatch.
"""
import json
import sys
from pathlib import Path

import duckdb
import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

run = Path(sys.argv[1])
expected = json.loads((run / "expected.json").read_text())
obs_shape = tuple(expected["obs_shape"])
obs_bytes = expected["obs_kind"] == "bytes"
failures = []


def check(cond, what):
    if not cond:
        failures.append(what)


# --- pyarrow: dataset over the Hive partitions, with the documented types -------------------------------
steps = ds.dataset(run / "steps", format="parquet", partitioning="hive").to_table()
check(steps.num_rows == expected["steps"], f"pyarrow steps rows {steps.num_rows} != {expected['steps']}")
types = {f.name: f.type for f in steps.schema}
for name, ty in [("index", pa.uint64()), ("episode_index", pa.uint64()), ("frame_index", pa.uint32()),
                 ("task_index", pa.uint16()), ("task_position", pa.uint16()), ("task_name", pa.string()),
                 ("task_step", pa.uint64()), ("phase", pa.string()), ("learner", pa.string()),
                 ("reward", pa.float32()), ("terminated", pa.bool_()), ("truncated", pa.bool_())]:
    check(types.get(name) == ty, f"pyarrow steps.{name} is {types.get(name)}, expected {ty}")
obs_len = int(np.prod(obs_shape))
if obs_bytes:
    check(types["observation"] == pa.binary(obs_len), f"observation type {types['observation']}")
else:
    check(types["observation"] == pa.list_(pa.field("item", pa.float32(), nullable=False), obs_len),
          f"observation type {types['observation']}")
check("task" in types, "pyarrow: no hive partition column `task`")
steps = steps.sort_by("index")
check(steps["index"].to_pylist() == list(range(expected["steps"])), "pyarrow: index is not 0..n")
reward_sum = float(np.sum(steps["reward"].to_numpy().astype(np.float64)))
check(abs(reward_sum - expected["reward_sum"]) < 1e-6, f"pyarrow reward sum {reward_sum} != {expected['reward_sum']}")
first = steps["observation"][0].as_py()
if obs_bytes:
    first_obs = np.frombuffer(first, dtype=np.uint8).reshape(obs_shape)
else:
    first_obs = np.asarray(first, dtype=np.float32).reshape(obs_shape)
check(np.array_equal(first_obs.reshape(-1), np.asarray(expected["first_obs"], dtype=first_obs.dtype)),
      "pyarrow: first observation differs")
meta = pq.read_schema(next((run / "steps").rglob("part-*.parquet"))).metadata
spaces = json.loads(meta[b"fame:spaces"])
check(spaces["observation"]["shape"] == list(obs_shape), f"fame:spaces shape {spaces['observation']['shape']}")
check(meta[b"fame:table"] == b"steps", "fame:table metadata")
episodes = ds.dataset(run / "episodes", format="parquet", partitioning="hive").to_table().sort_by("episode_index")
check(episodes.num_rows == expected["episodes"], f"pyarrow episodes rows {episodes.num_rows}")
check(episodes.schema.field("return").type == pa.float64(), "episodes.return type")
check(episodes.schema.field("success").nullable, "episodes.success nullable")
check(abs(sum(episodes["return"].to_pylist()) - expected["return_sum"]) < 1e-6, "pyarrow: return sum")
check(episodes["length"].to_pylist() == expected["lengths"], "pyarrow: episode lengths")

# --- polars: lazy scan with hive partitions and a pushed-down filter -------------------------------------
lf = pl.scan_parquet(str(run / "steps" / "**" / "*.parquet"), hive_partitioning=True)
df = lf.filter((pl.col("task") == 1) & (pl.col("task_step") >= 100)).select("index", "task_step", "reward").collect()
check(df.height == expected["task1_from_100"], f"polars filtered rows {df.height} != {expected['task1_from_100']}")
schema = lf.collect_schema()
check(schema["index"] == pl.UInt64 and schema["frame_index"] == pl.UInt32 and schema["reward"] == pl.Float32,
      f"polars types {schema}")
check(schema["observation"] == (pl.Binary if obs_bytes else pl.Array(pl.Float32, obs_len)),
      f"polars observation type {schema['observation']}")
ep = pl.read_parquet(str(run / "episodes" / "**" / "*.parquet"), hive_partitioning=True)
check(ep.height == expected["episodes"], "polars episodes rows")
check(abs(ep["return"].sum() - expected["return_sum"]) < 1e-6, "polars return sum")

# --- DuckDB: SQL over the partitioned tables ---------------------------------------------------------------
con = duckdb.connect()
steps_glob = str(run / "steps" / "*" / "*.parquet")
n, rsum, tasks = con.execute(
    f"select count(*), sum(reward), count(distinct task) from read_parquet('{steps_glob}', hive_partitioning=true)"
).fetchone()
check(n == expected["steps"], f"duckdb steps rows {n}")
check(abs(rsum - expected["reward_sum"]) < 1e-6, f"duckdb reward sum {rsum}")
check(tasks == expected["tasks"], f"duckdb distinct tasks {tasks}")
desc = {r[0]: r[1] for r in con.execute(f"describe select * from read_parquet('{steps_glob}')").fetchall()}
check(desc["index"] == "UBIGINT" and desc["reward"] == "FLOAT" and desc["terminated"] == "BOOLEAN",
      f"duckdb types {desc}")
ep_glob = str(run / "episodes" / "*" / "*.parquet")
(eps,) = con.execute(f"select count(*) from read_parquet('{ep_glob}', hive_partitioning=true)").fetchone()
check(eps == expected["episodes"], f"duckdb episodes {eps}")

# --- MCAP: the mcap reader with ROS 2 decoding, and rosbags ------------------------------------------------
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

bag = run / "mcap"
with open(bag / "run.mcap", "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    check(reader.get_header().profile == "ros2", "mcap profile")
    n_steps = n_eps = 0
    first_msg = None
    for schema, channel, message, decoded in reader.iter_decoded_messages():
        if channel.topic == "/fame/steps":
            if n_steps == 0:
                first_msg = decoded
            n_steps += 1
        elif channel.topic == "/fame/episodes":
            n_eps += 1
check(n_steps == expected["steps"] and n_eps == expected["episodes"], f"mcap counts {n_steps} {n_eps}")
check(first_msg is not None and first_msg.index == 0, "mcap first step")
msg_obs = first_msg.observation  # uint8[] decodes as bytes
msg_obs = np.frombuffer(msg_obs, np.uint8) if isinstance(msg_obs, bytes) else np.asarray(msg_obs, first_obs.dtype)
check(np.array_equal(msg_obs, first_obs.reshape(-1)), "mcap: first observation differs")

from rosbags.highlevel import AnyReader

with AnyReader([bag]) as reader:
    counts = {}
    rb_first = None
    for conn, timestamp, raw in reader.messages():
        counts[conn.topic] = counts.get(conn.topic, 0) + 1
        if conn.topic == "/fame/steps" and rb_first is None:
            rb_first = reader.deserialize(raw, conn.msgtype)
check(counts.get("/fame/steps") == expected["steps"], f"rosbags steps {counts}")
check(counts.get("/fame/episodes") == expected["episodes"], f"rosbags episodes {counts}")
check(rb_first is not None and int(rb_first.index) == 0 and rb_first.task_name == expected["first_task_name"],
      "rosbags first step")

if failures:
    print("outside readers disagree with fame:\n  " + "\n  ".join(failures))
    sys.exit(1)
print(f"outside readers agree: {expected['steps']} steps, {expected['episodes']} episodes")
