#!/usr/bin/env bash
# mypy --strict over the package as it installs: nav_tune/ with the stage folders
# (parsers/, sim/, replay/, smoother/, tuning/, reports/: pyproject.toml's
# wheel.packages) mapped in as subpackages (mypy cannot follow scikit-build-core's
# editable redirect, so a tree of symlinks stands in).
# MYPY names another mypy (make test-latest runs the newest one this way).
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
tree="$repo/build/typecheck"
rm -rf "$tree" && mkdir -p "$tree/nav_tune"
for entry in "$repo"/nav_tune/*; do ln -s "$entry" "$tree/nav_tune/$(basename "$entry")"; done
mypy="${MYPY:-$repo/.venv/bin/mypy}"
# The Python of the environment whose mypy runs (make test-latest passes another one).
stages="$("$(dirname "$mypy")/python" - "$repo/pyproject.toml" <<'PY'
import sys
try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib
with open(sys.argv[1], "rb") as f:
    packages = tomllib.load(f)["tool"]["scikit-build"]["wheel"]["packages"]
print(" ".join(target.split("/", 1)[1] for target in packages if "/" in target))
PY
)"
for stage in $stages; do ln -s "$repo/$stage" "$tree/nav_tune/$stage"; done
cd "$repo"
exec "$mypy" --config-file "$repo/pyproject.toml" "$tree/nav_tune" "$@"
