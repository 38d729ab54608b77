#!/usr/bin/env bash
# Re-record the project's regression baselines (ci/baselines/CASE/): generate the gate's stores from
# ci/scene.toml and ci/cascade.toml, run the shipped methods with their defaults and write the figures,
# then print a draft CHANGELOG.md entry (store digests and every figure that moved, before -> after).
# Add the entry to CHANGELOG.md with the reason: the test suite fails while the baselines' id is not in it.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
before=$(mktemp -d)
trap 'rm -rf "$before"' EXIT
cp -r ci/baselines/. "$before/"
"$PY" -m mmemp.regress --update-project-baselines "$@"
echo
echo "Draft CHANGELOG.md entry (write why the figures moved):"
echo
"$PY" -m mmemp.regress --changelog-entry "$before"
