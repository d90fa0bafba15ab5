#!/usr/bin/env bash
# Twenty-fourth session: is self-imitation's lift (chain7.sh RECORD=executed) the policy's own
# distribution, or only more data? The control: as many new expert demonstrations (gen_data, DART
# NOISE, key seed SEED, so disjoint from the 32 of seed 0) as the self-imitation union added
# successes, merged with the 32 (experiments.merge_data), and the same STEPS-step continuation of
# ft-staircase, scored the same way. Needs chain7.sh RECORD=executed for (NOISE, SEED); into
# results/placement_cpu/dagger/dartN[/seedS]/moredemos.
set -e
cd "$(dirname "$0")/../../.."
PY=${PY:-.venv/bin/python}
NOISE=${NOISE:-0.3} SEED=${SEED:-2026} STEPS=${STEPS:-500}
D=runs/placement/dart$NOISE O=results/placement_cpu/dagger/dart$NOISE R=$D
[ "$SEED" = 2026 ] || { R=$D/seed$SEED O=$O/seed$SEED; }
S=$R/dagger0self-data
[ -e $S/meta.json ] || { echo "run SEED=$SEED RECORD=executed chain7.sh first"; exit 1; }
# the self-imitation union's added successes: usable episodes minus the 32 demonstrations'
N=$($PY -c "import json; m=json.load(open('$S/meta.json')); print(round(m['expert_success_rate']*m['episodes'])-32)")
[ -e $R/demos$N-data/meta.json ] || $PY -m experiments.gen_data --suite=spatial --tasks=left_cube_to_bowl \
  --episodes_per_task=$N --exec_noise=$NOISE --seed=$SEED --out=$R/demos$N-data > $R/demos$N-data.log 2>&1
$PY -m experiments.merge_data --data=$D/data,$R/demos$N-data --out=$R/moredemos-data > $R/moredemos-data.log 2>&1
W=$R/ft-staircase-moredemos
grep -q "final:" $W.log 2>/dev/null || $PY -m experiments.train --preset=small --batch_size=16 --eval_every=100 \
  --save_every=100 --seed=$SEED --data=$R/moredemos-data --init_from=$R/ft-staircase --schedule=staircase \
  --steps=$STEPS --workdir=$W > $W.log 2>&1
[ -e $O/moredemos/staircase.json ] || $PY -m experiments.sweep --workdir=$W --groups=staircase,refresh \
  --staircase_h_exec=10 --episodes_per_task=50 --nobench --which=latest --out=$O/moredemos > $W.sweep.log 2>&1
cp $R/moredemos-data/meta.json $O/moredemos_data_meta.json
echo finished "N=$N"
