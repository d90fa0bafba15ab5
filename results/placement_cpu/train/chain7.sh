#!/usr/bin/env bash
# Twenty-second session: chain6.sh's DAgger arm at another beta (BETA=0: the policy alone drives
# the env, the expert only labels; training keeps the episodes the policy itself solved, so
# EPISODES = 128 collected at beta 0, where the policy solves ~1 in 6 of the collection keys).
# Twenty-third session: LABELLER=feedback (the script re-reads its grasp phase off the state) and
# KEEP=all (every stable episode trains, failures too, as DAgger does; run with EPISODES=32);
# RECORD=executed (the actions that ran as targets: at beta 0 self-imitation, the control).
# Twenty-fourth session: AGGREGATE=0 trains on the collected episodes alone, without the 32
# demonstrations (dir suffix only): with RECORD=executed, the refresh on the policy's frames alone.
# Needs chain6.sh's ft-staircase for (NOISE, SEED); into
# results/placement_cpu/dagger/dartN[/seedS]/daggerB[fb][all] (daggerBself for RECORD=executed, ...only for AGGREGATE=0).
set -e
cd "$(dirname "$0")/../../.."
PY=${PY:-.venv/bin/python}
NOISE=${NOISE:-0.3} SEED=${SEED:-2026} BETA=${BETA:-0} STEPS=${STEPS:-500} EPISODES=${EPISODES:-128}
LABELLER=${LABELLER:-script} KEEP=${KEEP:-success} RECORD=${RECORD:-labels} AGGREGATE=${AGGREGATE:-1}
A=$BETA; [ $LABELLER = feedback ] && A=${A}fb; [ $KEEP = all ] && A=${A}all; [ $RECORD = executed ] && A=${A}self
AGG=--aggregate; [ $AGGREGATE = 1 ] || { A=${A}only AGG=--noaggregate; }
D=runs/placement/dart$NOISE O=results/placement_cpu/dagger/dart$NOISE R=$D
[ "$SEED" = 2026 ] || { R=$D/seed$SEED O=$O/seed$SEED; }
grep -q "final:" $R/ft-staircase.log || { echo "run chain6.sh for NOISE=$NOISE SEED=$SEED first"; exit 1; }
W=$R/ft-staircase-dagger$A
$PY -m experiments.dagger --workdir=$R/ft-staircase --data=$D/data --beta=$BETA --episodes_per_task=$EPISODES \
  --labeller=$LABELLER --keep=$KEEP --record=$RECORD $AGG --seed=0 --out=$R/dagger$A-data > $R/dagger$A-data.log 2>&1
grep -q "final:" $W.log 2>/dev/null || $PY -m experiments.train --preset=small --batch_size=16 --eval_every=100 \
  --save_every=100 --seed=$SEED --data=$R/dagger$A-data --init_from=$R/ft-staircase --schedule=staircase \
  --steps=$STEPS --workdir=$W > $W.log 2>&1
[ -e $O/dagger$A/staircase.json ] || $PY -m experiments.sweep --workdir=$W --groups=staircase,refresh \
  --staircase_h_exec=10 --episodes_per_task=50 --nobench --which=latest --out=$O/dagger$A > $W.sweep.log 2>&1
cp $R/dagger$A-data/meta.json $O/dagger${A}_data_meta.json
echo finished
