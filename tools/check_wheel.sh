#!/usr/bin/env bash
# Build the wheel, install it in a fresh venv (no source tree on the path),
# import every module of the package and type-check the installed package.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
# The isolated build environment and the test venv take the pinned versions too.
export PIP_CONSTRAINT="$repo/constraints.txt"
"$repo/.venv/bin/python" -m build --wheel --outdir "$work/dist" "$repo" >"$work/build.log" 2>&1 || {
  cat "$work/build.log"; exit 1; }
python3 -m venv "$work/venv"
"$work/venv/bin/pip" install -q "$work"/dist/*.whl mypy scipy-stubs types-pyserial
cd "$work"
"$work/venv/bin/python" - <<'PY'
import importlib, pathlib, pkgutil
import nav_tune
names = [m.name for m in pkgutil.walk_packages(nav_tune.__path__, "nav_tune.")]
for name in names:
    importlib.import_module(name)
inc = pathlib.Path(nav_tune.get_include())
assert (inc / "nav_tune" / "framing.hpp").is_file(), inc
assert "site-packages" in nav_tune.__file__, nav_tune.__file__
from nav_tune import _native
from nav_tune.replay import kernel
# On a CPU with AVX2/FMA the wheel must carry (and the replay pick) the x86-64-v3 build.
assert not _native.cpu_has_x86_64_v3() or kernel.name() == "x86-64-v3", kernel.available()
print(f"wheel OK: imported {len(names)} modules from {pathlib.Path(nav_tune.__file__).parent}")
print(f"replay kernel: {kernel.name()}")
PY
"$work/venv/bin/nav-tune" --version
"$work/venv/bin/python" -m mypy --config-file "$repo/pyproject.toml" -p nav_tune
