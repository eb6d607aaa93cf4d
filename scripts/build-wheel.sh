#!/usr/bin/env bash
# The Python package's wheel with the `fame` program inside, as ruff and other Rust tools ship theirs:
# `pip install fame_crl-*.whl` puts `fame` on the environment's PATH (the wheel's `.data/scripts/`), where
# the package's jobs find it. Usage: scripts/build-wheel.sh [OUT_DIR] (default target/wheels); prints the
# wheel's path. With FAME_BIN set, that binary goes in (the test suite's, already built); else it is built.
#
# The binary embeds the Python it was built against (the gymnasium bridge links libpython 3.11): the wheel
# is for that Python on this platform, not a portable manylinux build.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="$(mkdir -p "${1:-$root/target/wheels}" && cd "${1:-$root/target/wheels}" && pwd)"
cd "$root"
bash scripts/setup.sh
export PYO3_PYTHON="$root/.venv/bin/python"
binary="${FAME_BIN:-}"
if [ -z "$binary" ]; then
  cargo build --release --quiet --bin fame
  binary="${CARGO_TARGET_DIR:-$root/target}/release/fame"
fi
# A copy of python/ beside it (so its path dependencies, ../envs, resolve) whose pyproject adds the data
# directory: python/ itself stays what `pip install ./python` builds, the package without the program.
stage="$root/.wheel-stage"
rm -rf "$stage"
trap 'rm -rf "$stage"' EXIT
mkdir -p "$stage/wheel-data/scripts"
cp -r python/Cargo.toml python/Cargo.lock python/README.md python/src python/pysrc "$stage/"
rm -f "$stage"/pysrc/fame/*.so "$stage"/pysrc/fame/*.pyd
sed 's|^features = \[\]$|features = []\ndata = "wheel-data"|' python/pyproject.toml > "$stage/pyproject.toml"
grep -q '^data = "wheel-data"$' "$stage/pyproject.toml" || { echo "build-wheel: python/pyproject.toml has no 'features = []' line to add the data directory after" >&2; exit 1; }
install -m 755 "$binary" "$stage/wheel-data/scripts/fame"
strip "$stage/wheel-data/scripts/fame" 2>/dev/null || true
VIRTUAL_ENV="$root/.venv" CARGO_TARGET_DIR="${FAME_PYTHON_TARGET:-$HOME/.cache/fame-python-target}" \
  "$root/.venv/bin/maturin" build --release --quiet -m "$stage/Cargo.toml" -o "$out" >&2
ls -t "$out"/fame_crl-*.whl | head -1
