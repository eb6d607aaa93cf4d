"""The machine a PyTorch benchmark ran on, in the line fame's Rust benchmarks print (envs/src/machine.rs):
the CPU model, its widest vector ISA, its cores and its nominal f32 peak per core (clock x lanes x FMA x 2
units), so that figures from different machines compare as fractions of what each could do."""

import os
import re


def machine_line() -> str:
    try:
        info = open("/proc/cpuinfo").read()
    except OSError:
        info = ""
    model = next((l.split(":", 1)[1].strip() for l in info.splitlines() if l.startswith("model name")), "unknown CPU")
    flags = next((l.split(":", 1)[1].split() for l in info.splitlines() if l.startswith("flags")), [])
    isa, lanes = ("AVX-512", 16) if "avx512f" in flags else ("AVX2", 8) if "avx2" in flags else ("none", 1)
    m = re.search(r"@\s*([\d.]+)\s*GHz", model)
    mhz = next((l.split(":", 1)[1].strip() for l in info.splitlines() if l.startswith("cpu MHz")), None)
    ghz = float(m.group(1)) if m else (float(mhz) / 1000 if mhz else None)
    cores = len(os.sched_getaffinity(0))
    peak = f"{ghz * lanes * 4:.0f} GFLOP/s per core" if ghz else "unknown"
    return f"machine: {model}, {isa}, {cores} cores, nominal f32 peak {peak} (clock x {lanes} lanes x FMA x 2 units)"


if __name__ == "__main__":
    print(machine_line())
