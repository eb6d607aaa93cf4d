"""`fame sweep`'s driver: runs the cells of a sweep as Ray tasks, each one `fame run` of its config into its
run directory (`--resume` where the run exists). fame runs this with the project's Python and reads its
stdout; the sweep manifest is written by fame alone.

    python sweep_ray.py < SPEC.json

SPEC: {"address": null | "HOST:PORT" | "auto", "fame": FAME_BINARY, "cpus": per cell, "gpus": per cell,
"retries": N, "env": {VAR: VALUE} for every cell, "local_cpus": null | N, "sweep": the sweep directory,
"created": its manifest's `created` (what every node must read there), "cells": [{"name", "config", "out"}]}. With no address Ray starts a local instance on this machine (as many
cells at once as its CPUs allow); with one it joins that cluster, whose every node must see the same paths.

A cell whose `fame run` fails, or whose worker or node dies, is retried up to `retries` times by Ray
(`max_retries`, `retry_exceptions`); each retry resumes the run from its last complete task. The `fame run`
process dies with the worker that started it (PR_SET_PDEATHSIG); a run still locked by a writer on its way
out (a killed sweep's) is waited for, up to a minute, before the attempt counts as failed.

Prints one JSON object per line: {"event": "cluster", "cpus", "gpus", "nodes": [{"node", "cpus"}]} once,
then {"event": "done", "cell", "node", "seconds"} or {"event": "failed", "cell", "error"} per cell as it
ends, then {"event": "end"}. Exits 2 with a message on stderr when the cluster cannot be used.
"""

import ctypes
import json
import os
import signal
import socket
import subprocess
import sys
import time


def emit(event: dict) -> None:
    print(json.dumps(event), flush=True)


PR_SET_PDEATHSIG = 1


def die_with_parent(libc, sig: int, parent: int) -> None:
    """Has the kernel send `sig` to this process when its parent dies (Linux PR_SET_PDEATHSIG); exits at once
    if the parent `parent` is already gone (it may die before the call). `libc` is loaded before any fork,
    so the child of a (threaded) Ray worker only calls into it."""
    libc.prctl(PR_SET_PDEATHSIG, sig)
    if os.getppid() != parent:
        os._exit(1)


def stop(signum, frame):
    raise SystemExit(128 + signum)


def run_cell(fame: str, config: str, out: str, env: dict) -> dict:
    """One `fame run` of a cell on whichever node Ray placed it; raises (so Ray retries) when it fails."""
    start = time.time()
    parent, libc = os.getpid(), ctypes.CDLL(None, use_errno=True)
    for wait in range(30):
        resume = os.path.exists(os.path.join(out, "manifest.json"))
        cmd = [fame, "run", config, "--out", out] + (["--resume"] if resume else [])
        proc = subprocess.run(
            cmd, env={**os.environ, **env}, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            preexec_fn=lambda: die_with_parent(libc, signal.SIGKILL, parent),
        )
        # Refused because the run's lock is held: the writer of an earlier attempt is still going down.
        locked = proc.returncode != 0 and proc.stderr.rstrip().endswith("fame-error: refused") and "lock" in proc.stderr
        if not locked:
            break
        time.sleep(2)
    if proc.returncode != 0:
        lines = [l for l in proc.stderr.splitlines() if l.strip() and not l.startswith("fame-error:")]
        raise RuntimeError(f"`fame run` exited {proc.returncode} on {node_name()}: {lines[-1] if lines else '(no message)'}")
    return {"node": node_name(), "seconds": time.time() - start}


def node_name() -> str:
    """The host and the Ray node (several nodes may share a host)."""
    import ray

    return f"{socket.gethostname()}/{ray.get_runtime_context().get_node_id()[:8]}"


def check_node(fame: str, sweep: str, created: str) -> dict:
    """What a node lacks of what the cells need: the fame binary, and the sweep directory as this sweep's
    node sees it (its manifest with the same `created`: the same file system, not a copy)."""
    missing = [] if os.path.exists(fame) else [fame]
    try:
        with open(os.path.join(sweep, "sweep.json")) as f:
            if json.load(f).get("created") != created:
                missing.append(f"{sweep} (another sweep's directory: is it shared?)")
    except (OSError, ValueError):
        missing.append(f"{sweep}/sweep.json")
    return {"node": socket.gethostname(), "missing": missing}


def main() -> int:
    # When `fame sweep` dies, so does this driver, and with it (ray.shutdown in the finally below) the local
    # Ray instance, its workers and their `fame run`s: a killed sweep leaves no writer behind.
    signal.signal(signal.SIGTERM, stop)
    die_with_parent(ctypes.CDLL(None, use_errno=True), signal.SIGTERM, os.getppid())
    spec = json.load(sys.stdin)
    try:
        import ray
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
    except ImportError as e:
        print(f"the project's Python has no Ray ({e}): run scripts/setup.sh, or pip install ray into FAME_PYTHON", file=sys.stderr)
        return 2
    address = spec.get("address") or "local"
    init = dict(address=address, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    if address == "local" and spec.get("local_cpus"):
        init["num_cpus"] = spec["local_cpus"]
    try:
        ray.init(**init)
    except Exception as e:  # Ray raises ConnectionError, RuntimeError, ValueError... for a bad address
        print(f"Ray could not {'start' if address == 'local' else 'join ' + address}: {e}", file=sys.stderr)
        return 2
    try:
        return drive(ray, NodeAffinitySchedulingStrategy, spec)
    finally:
        ray.shutdown()


def drive(ray, NodeAffinitySchedulingStrategy, spec: dict) -> int:
    resources = ray.cluster_resources()
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    emit({
        "event": "cluster",
        "cpus": resources.get("CPU", 0),
        "gpus": resources.get("GPU", 0),
        "nodes": [{"node": n.get("NodeManagerHostname", n.get("NodeManagerAddress")), "cpus": n.get("Resources", {}).get("CPU", 0)} for n in nodes],
    })
    # A cell runs on one node: some node must have what one cell takes, or Ray would queue it forever.
    cpus, gpus = spec["cpus"], spec.get("gpus", 0)
    if not any(n.get("Resources", {}).get("CPU", 0) >= cpus and n.get("Resources", {}).get("GPU", 0) >= gpus for n in nodes):
        print(f"no node of the Ray cluster has the {cpus} CPUs and {gpus} GPUs a cell takes (resources.cpus, "
              f"resources.gpus); its nodes: {[n.get('Resources', {}) for n in nodes]}", file=sys.stderr)
        return 2
    # Every node sees the binary and the sweep directory (a task pinned to each node checks).
    checks = []
    for n in nodes:
        strategy = NodeAffinitySchedulingStrategy(node_id=n["NodeID"], soft=False)
        checks.append(ray.remote(num_cpus=0)(check_node).options(scheduling_strategy=strategy).remote(spec["fame"], spec["sweep"], spec["created"]))
    lacking = [c for c in ray.get(checks) if c["missing"]]
    if lacking:
        shown = "; ".join(f"{c['node']} lacks {', '.join(c['missing'])}" for c in lacking)
        print(f"every node of the cluster must see the fame binary and the sweep directory at the same paths: {shown}", file=sys.stderr)
        return 2

    task = ray.remote(run_cell).options(
        num_cpus=spec["cpus"], num_gpus=spec.get("gpus", 0), max_retries=spec["retries"], retry_exceptions=True
    )
    pending = {task.remote(spec["fame"], c["config"], c["out"], spec.get("env", {})): c["name"] for c in spec["cells"]}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for ref in ready:
            name = pending.pop(ref)
            try:
                result = ray.get(ref)
                emit({"event": "done", "cell": name, **result})
            except Exception as e:  # the cell's last attempt failed: RayTaskError, WorkerCrashedError, ...
                cause = getattr(e, "cause", None) or e
                emit({"event": "failed", "cell": name, "error": str(cause).strip().splitlines()[-1] if str(cause).strip() else type(cause).__name__})
    emit({"event": "end"})
    return 0


if __name__ == "__main__":
    sys.exit(main())
