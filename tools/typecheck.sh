#!/usr/bin/env bash
# mypy --strict over the package as it installs: nav_tune/ with parsers/, sim/,
# replay/, smoother/, reports/ mapped in as subpackages (mypy cannot follow
# scikit-build-core's editable redirect, so a tree of symlinks stands in).
# MYPY names another mypy (make test-latest runs the newest one this way).
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
tree="$repo/build/typecheck"
rm -rf "$tree" && mkdir -p "$tree/nav_tune"
for entry in "$repo"/nav_tune/*; do ln -s "$entry" "$tree/nav_tune/$(basename "$entry")"; done
for stage in parsers sim replay smoother reports; do ln -s "$repo/$stage" "$tree/nav_tune/$stage"; done
cd "$repo"
exec "${MYPY:-$repo/.venv/bin/mypy}" --config-file "$repo/pyproject.toml" "$tree/nav_tune" "$@"
