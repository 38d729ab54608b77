#!/usr/bin/env bash
# Re-record the project's regression baselines (ci/baselines/): generate the CI store from
# ci/scene.toml, run the shipped pipeline (CA-CFAR, OS-CFAR, generator, refinement) with its
# defaults and write the figures. Commit the result with a message that says why they moved.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
"$PY" -m mmemp.regress --update-project-baselines "$@"
git --no-pager diff --stat -- ci/baselines || true
echo "Check the diff above, then commit ci/baselines with the reason the figures moved."
