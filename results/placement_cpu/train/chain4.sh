#!/usr/bin/env bash
# Eighteenth session: vanilla with one Euler step (--n_steps=1) at H_exec 10 and 50 on the
# placement study's fine-tuned vanilla checkpoint. Two questions: is the staircase's lead at
# H_exec 10 (74.7 against vanilla(10)'s 52.7) the one-step readout of its first sub-chunk, and
# does vanilla's fall on DART data (60 -> 18) come from five steps sampling a wider chunk
# distribution?
# DATA=plain: seed 2026 of chain.sh; DATA=dart NOISE=S: chain3.sh. A fresh checkout has no runs/,
# so those scripts rebuild the checkpoints first (same data keys, same seeds; results that exist
# are skipped). A rerun of vanilla(10) into runs/ then checks that the rebuilt checkpoint scores
# what the committed result says.
set -e
cd "$(dirname "$0")/../../.."
PY=${PY:-.venv/bin/python}
T=results/placement_cpu/train
if [ "${DATA:-plain}" = plain ]; then
  R=runs/placement O=results/placement_cpu
  REPORT=0 bash $T/chain.sh  # the seed report of placement_cpu stays as committed
else
  NOISE=${NOISE:-0.3} R=runs/placement/dart${NOISE:-0.3} O=results/placement_cpu/dart${NOISE:-0.3}
  NOISE=$NOISE bash $T/chain3.sh
fi
sw="--workdir=$R/ft-staircase --vanilla_workdir=$R/ft-vanilla --groups=vanilla --episodes_per_task=50 --which=best --nobench"
$PY -m experiments.sweep $sw --vanilla_h_exec=10 --out=$R/repro > $R/repro.log 2>&1
$PY -c "import json, sys; a, b = ((r['successes'], r['counters']['steps']) for r in map(json.load, map(open, sys.argv[1:]))); \
print('rebuilt checkpoint reproduces vanilla(10) (successes, mean steps):', a == b, a, b)" $R/repro/vanilla_h10.json $O/vanilla_h10.json
$PY -m experiments.sweep $sw --vanilla_h_exec=10,50 --n_steps=1 --out=$O/one_step > $R/one_step.log 2>&1
echo finished
