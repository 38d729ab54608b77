#!/usr/bin/env bash
# The main job: a short default scenario (radar + camera + IMU) through the pipeline to a
# report under reports/<scene>/. Safe to rerun: the simulation resumes (--resume), every later stage
# replaces its own output (--force; without it a command refuses an existing output).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
SCENE=${SCENE:-scenes/urban_crossing.toml}
FRAMES=${FRAMES:-10}
NAME=$(basename "$SCENE" .toml)
OUT=${OUT:-runs/$NAME}
REPORT=reports/$NAME
BIN=.venv/bin

# 1. simulate: radar, camera, IMU and their truth
$BIN/simtest generate "$SCENE" -o "$OUT" --frames "$FRAMES" --resume
$BIN/simtest report "$OUT" -o "$REPORT" --force
# 2. baselines: CFAR point clouds scored against the truth, and the threshold trade-off
for method in ca-cfar os-cfar; do
  $BIN/mmemp baseline "$OUT" --method "$method" --force -q
  $BIN/mmemp evaluate "$OUT" --points "$OUT/points/$method" -q
  $BIN/mmemp baseline "$OUT" --method "$method" --sweep 1:8 --report "$REPORT/baselines" --force -q
done
# 3. dynamic visual-inertial reconstruction and the label matrices it gives the generator
$BIN/mmemp reconstruct "$OUT" --variant ground-plane --force -q
# 4. generator: the shipped RDM -> point-cloud network, scored like the baselines
$BIN/mmemp enhance "$OUT" --force -q
$BIN/mmemp evaluate "$OUT" --points "$OUT/points/generator" -q
# 5. refinement, Algorithm 1 with the expected-count rule and per-object radii from the reconstruction;
#    score the marks and the refined cloud
$BIN/mmemp refine "$OUT" --points "$OUT/points/os-cfar" --rule expected -o "$OUT/points/os-cfar_refined" --force -q
$BIN/mmemp evaluate "$OUT" --points "$OUT/points/os-cfar_refined" -q
$BIN/mmemp evaluate "$OUT" --points "$OUT/points/os-cfar_refined/refined" -q
# 5b. the default rule: the learned ghost classifier over the same evidence and Doppler consistency
$BIN/mmemp refine "$OUT" --points "$OUT/points/os-cfar" -o "$OUT/points/os-cfar_learned" --force -q
$BIN/mmemp evaluate "$OUT" --points "$OUT/points/os-cfar_learned" -q
$BIN/mmemp evaluate "$OUT" --points "$OUT/points/os-cfar_learned/refined" -q
$BIN/mmemp evaluate "$OUT" --points "$OUT/points/os-cfar" --truth camera -q
$BIN/mmemp report "$OUT" -o "$REPORT" --force

# The paper's method on the paper's radar: a short drive down the lab hall with the AWR2243 cascade,
# mmEMP (the shipped DVIR-label generator, then the learned refinement) beside OS-CFAR, and the
# truth-label generator as the reference a deployment never has (mmemp/models/weights/README.md)
CSCENE=${CSCENE:-scenes/paper_lab.toml}
CFRAMES=${CFRAMES:-6}
COUT=${COUT:-runs/$(basename "$CSCENE" .toml)}
W=mmemp/models/weights
$BIN/simtest generate "$CSCENE" -o "$COUT" --frames "$CFRAMES" --resume
$BIN/mmemp baseline "$COUT" --method os-cfar --force -q
$BIN/mmemp enhance "$COUT" --model $W/generator_cascade_dvir.pt -o "$COUT/points/dvir-generator" --force -q
$BIN/mmemp refine "$COUT" --points "$COUT/points/dvir-generator" -o "$COUT/points/mmEMP" --force -q
$BIN/mmemp enhance "$COUT" --model $W/generator_cascade_truth.pt -o "$COUT/points/truth-generator" --force -q
for p in os-cfar dvir-generator mmEMP/refined truth-generator; do
  $BIN/mmemp evaluate "$COUT" --points "$COUT/points/$p" -q
  $BIN/mmemp evaluate "$COUT" --points "$COUT/points/$p" --truth camera -q
done
$BIN/mmemp report "$COUT" -o "$REPORT/cascade" --force
echo "report: $REPORT/README.md (the cascade drive: $REPORT/cascade/README.md)"
