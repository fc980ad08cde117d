#!/usr/bin/env bash
# Regenerate tests/reference/golden.json with the JAX reference and fail (exit 1, with a diff
# summary) if it differs from the committed file, so the file cannot drift from the script.
#
# Usage: tests/reference/check.sh            check (CI calls this before `cargo test`)
#        tests/reference/check.sh --update   regenerate and overwrite the committed file
#
# Creates (or reuses) the virtual environment .venv-jax in the repository root from the pinned
# tests/reference/requirements.txt; it is rebuilt when that file changes.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
venv="$root/.venv-jax"
req="$here/requirements.txt"
stamp="$venv/.requirements.sha256"
want="$(sha256sum "$req" | cut -d' ' -f1)"
if [ ! -x "$venv/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null || true)" != "$want" ]; then
    echo "check.sh: installing $req into $venv"
    python3 -m venv "$venv"
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$req"
    echo "$want" >"$stamp"
fi
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
"$venv/bin/python" "$here/jax_reference.py" "$tmp/golden.json"
if [ "${1:-}" = "--update" ]; then
    cp "$tmp/golden.json" "$here/golden.json"
    echo "check.sh: updated $here/golden.json"
    exit 0
fi
"$venv/bin/python" "$here/compare_golden.py" --self-test "$here/golden.json"
"$venv/bin/python" "$here/compare_golden.py" "$here/golden.json" "$tmp/golden.json"
