#!/usr/bin/env python3
"""Fingerprint a fame run directory: one sha256 per artifact, of its canonical content.

Usage:
  fingerprint.py RUN_DIR [> fp.json]     print {artifact name: sha256} as JSON (sorted keys)
  fingerprint.py --diff A.json B.json    print the entries that differ or exist on one side only; exit 1 if any

What each entry covers (names are paths relative to RUN_DIR):
  <dir>  (e.g. steps/task=00, episodes/task=01, evals, meta_buffer/after_task=02, variants/V/evals)
      every part-*.parquet of that directory read with pyarrow and concatenated; the Arrow schema (names,
      types incl. list child names, nullability, fame:* metadata) and the rows sorted by the table's keys (steps: index; episodes:
      episode_index; meta_buffer: after_task, source_task_position, source_index; evals: every non-float
      column), columns in schema order, hashed as the repr of to_pylist (exact for floats). How the rows are
      split into parts and row groups, and Parquet's file-level metadata (created_by), are not covered.
  <ckpt>/model.safetensors   tensors sorted by name: name, dtype, shape, raw bytes; plus the header
      __metadata__ with the embedded card (fame:card) stripped of time fields like card.json.
  <...>.json                 every JSON file (manifest.json, card.json, warmup/, integration/, metrics.json,
      variants/*/variant.json, curate.json, ...) with time/duration keys removed (DROP_KEYS below) and the
      absolute run path replaced by "<RUN>"; manifest.json also loses `versions`.
  <...>.onnx and any other file  raw bytes.
Hidden files (.fame.lock, variants/.V.lock: pid and command line; .fame-output.json; temporaries) are skipped.
"""
import hashlib
import json
import os
import re
import struct
import sys

import pyarrow as pa
import pyarrow.parquet as pq

# Keys dropped from JSON records, at any depth, because they hold wall-clock times or durations:
#   created  (manifest, card.json, the card in safetensors metadata, variant.json)
#   updated  (manifest and each of its `artifacts`)
#   seconds  (integration/after_task=NN.json; also eval and run summaries)
# and, defensively, any key named time/elapsed/duration/started/finished or ending in _at, _time, _seconds,
# _secs, _ms, per_second (rates measured against the clock).
DROP_KEYS = {"created", "updated", "seconds", "time", "elapsed", "duration", "started", "finished", "timestamp"}
DROP_RE = re.compile(r".*(_at|_time|_seconds|_secs|_ms|per_second|_elapsed|_duration)$")
# Top-level manifest keys dropped: what built the run (fame version and git commit, crate and Python versions).
MANIFEST_DROP = {"versions"}

SORT_KEYS = {
    "steps": ["index"],
    "episodes": ["episode_index"],
    "meta_buffer": ["after_task", "source_task_position", "source_index"],
}
BATCH = 8192


def dropped(key):
    return key in DROP_KEYS or bool(DROP_RE.match(key))


def scrub(value, run):
    """The JSON value without time keys, with the run's absolute path made relative."""
    if isinstance(value, dict):
        return {k: scrub(v, run) for k, v in value.items() if not dropped(k)}
    if isinstance(value, list):
        return [scrub(v, run) for v in value]
    if isinstance(value, str):
        for r in run:
            value = value.replace(r, "<RUN>")
    return value


def sha(data):
    return hashlib.sha256(data).hexdigest()


def json_digest(obj):
    return sha(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode())


def table_digest(files):
    t = pa.concat_tables([pq.read_table(f) for f in sorted(files)])
    name = (t.schema.metadata or {}).get(b"fame:table", b"").decode()
    keys = SORT_KEYS.get(name) or [
        f.name for f in t.schema
        if not (pa.types.is_floating(f.type) or pa.types.is_binary(f.type) or pa.types.is_fixed_size_binary(f.type)
                or pa.types.is_list(f.type) or pa.types.is_fixed_size_list(f.type))
    ]
    t = t.sort_by([(k, "ascending") for k in keys])
    h = hashlib.sha256()
    meta = sorted((t.schema.metadata or {}).items())
    h.update(repr([(f.name, str(f.type), f.nullable) for f in t.schema]).encode())
    h.update(repr(meta).encode())
    h.update(str(t.num_rows).encode())
    for col in t.columns:
        for off in range(0, t.num_rows, BATCH):
            h.update(repr(col.slice(off, BATCH).to_pylist()).encode())
    return h.hexdigest()


def safetensors_digest(path, run):
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
        data = f.read()
    meta = header.pop("__metadata__", {}) or {}
    if "fame:card" in meta:
        meta["fame:card"] = scrub(json.loads(meta["fame:card"]), run)
    h = hashlib.sha256(json_digest(meta).encode())
    for name in sorted(header):
        info = header[name]
        a, b = info["data_offsets"]
        h.update(json.dumps([name, info["dtype"], info["shape"]]).encode())
        h.update(data[a:b])
    return h.hexdigest()


def fingerprint(root):
    root = os.path.abspath(root)
    run = sorted({root, os.path.realpath(root)}, key=len, reverse=True)
    out = {}
    for d, dirs, files in os.walk(root):
        dirs[:] = sorted(x for x in dirs if not x.startswith("."))
        rel = os.path.relpath(d, root)
        parts = [os.path.join(d, f) for f in files if f.endswith(".parquet") and not f.startswith(".")]
        if parts:
            out[rel] = table_digest(parts)
        for f in sorted(files):
            if f.startswith(".") or f.endswith(".parquet"):
                continue
            p, name = os.path.join(d, f), os.path.normpath(os.path.join(rel, f))
            if f.endswith(".json"):
                with open(p) as fh:
                    obj = json.load(fh)
                if name == "manifest.json":
                    obj = {k: v for k, v in obj.items() if k not in MANIFEST_DROP}
                out[name] = json_digest(scrub(obj, run))
            elif f.endswith(".safetensors"):
                out[name] = safetensors_digest(p, run)
            else:  # model.onnx, model-task=NN.onnx, mcap, reports: raw bytes
                with open(p, "rb") as fh:
                    out[name] = sha(fh.read())
    return dict(sorted(out.items()))


def diff(a_path, b_path):
    for p in (a_path, b_path):
        if not os.path.exists(p):
            print(f"missing fingerprint file: {p}")
            return 1
    a, b = (json.load(open(p)) for p in (a_path, b_path))
    bad = 0
    for k in sorted(set(a) | set(b)):
        if k not in b:
            print(f"only in {a_path}: {k}")
        elif k not in a:
            print(f"only in {b_path}: {k}")
        elif a[k] != b[k]:
            print(f"differs: {k}")
        else:
            continue
        bad += 1
    return 1 if bad else 0


def main(argv):
    if len(argv) == 4 and argv[1] == "--diff":
        return diff(argv[2], argv[3])
    if len(argv) == 2 and not argv[1].startswith("-"):
        json.dump(fingerprint(argv[1]), sys.stdout, indent=1)
        print()
        return 0
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv))
