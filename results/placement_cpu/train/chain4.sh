#!/usr/bin/env bash
# Eighteenth session: vanilla with one Euler step (--n_steps=1) at H_exec 10 and 50 on the
# placement study's fine-tuned vanilla checkpoint. Two questions: is the staircase's lead at
# H_exec 10 (74.7 against vanilla(10)'s 52.7) the one-step readout of its first sub-chunk, and
# does vanilla's fall on DART data (60 -> 18) come from five steps sampling a wider chunk
# distribution?
# DATA=plain: chain.sh (SEED=2027 or 2028 for its other training seeds, nineteenth session);
# DATA=dart NOISE=S: chain3.sh (SEED=2027 or 2028 too, twentieth session). A fresh checkout has no runs/,
# so those scripts rebuild the checkpoints first (same data keys, same seeds; results that exist
# are skipped). For plain data the committed rows are rerun on the rebuilt checkpoints (into
# placement_cpu/rebuild, the one-step rows beside them), so that the one-step rows compare with
# rows of the same weights (CPU training is not bit-reproducible across processes: vanilla(10)
# 27 successes rebuilt against 30 committed).
set -e
cd "$(dirname "$0")/../../.."
PY=${PY:-.venv/bin/python}
T=results/placement_cpu/train DATA=${DATA:-plain} SEED=${SEED:-2026}
if [ "$DATA" = plain ]; then
  R=runs/placement O=results/placement_cpu
  [ "$SEED" = 2026 ] || { R=$R/seed$SEED O=$O/seed$SEED; }
  B=$O/rebuild
  SEED=$SEED REPORT=0 bash $T/chain.sh  # the seed reports stay as committed
else
  NOISE=${NOISE:-0.3}; R=runs/placement/dart$NOISE O=results/placement_cpu/dart$NOISE
  [ "$SEED" = 2026 ] || { R=$R/seed$SEED O=$O/seed$SEED; }
  B=$O
  SEED=$SEED NOISE=$NOISE bash $T/chain3.sh
fi
sw="--workdir=$R/ft-staircase --vanilla_workdir=$R/ft-vanilla --episodes_per_task=50 --which=best --nobench"
if [ "$DATA" = plain ]; then  # the committed rows came from checkpoints this run rebuilt
  $PY -m experiments.sweep $sw --groups=vanilla,staircase --vanilla_h_exec=10,50 --staircase_h_exec=10 \
    --out=$B > $R/repro.log 2>&1
  for n in vanilla_h10 vanilla_h50 staircase staircase_h10; do
    $PY -c "import json, sys; a, b = ((r['successes'], r['counters']['steps']) for r in map(json.load, map(open, sys.argv[2:]))); \
print(sys.argv[1], 'rebuilt (successes, mean steps):', a, 'committed:', b)" $n $B/$n.json $O/$n.json
  done
fi
$PY -m experiments.sweep $sw --groups=vanilla --vanilla_h_exec=10,50 --n_steps=1 --out=$B/one_step > $R/one_step.log 2>&1
echo finished
