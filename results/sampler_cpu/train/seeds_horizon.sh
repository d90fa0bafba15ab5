#!/usr/bin/env bash
# Tenth session: the rows of horizon.sh and vanilla_seeds.sh for the staircase seeds of seeds.sh
# (each waits for its checkpoint): the staircase at H_exec 10 and 20 and the vanilla sampler at
# H_exec 10 with 1 step; the vanilla checkpoints (seeds 2026, 2027) at H_exec 20 and 30 with 10
# Euler steps, for SR vs H_exec next to the staircase's. 50 test episodes each.
set -e
cd /work/main
PY=.venv/bin/python
R=runs/diag
O=results/sampler_cpu
ev="--episodes_per_task=50 --which=best --nobench"
run() { local out=$O/$1.json; shift; [ -e $out ] || $PY -m experiments.eval $ev "$@" --out=$out; }
for v in train-vanilla:vanilla vanilla-2027:vanilla-2027; do  # both trained before this runs
  for h in 20 30; do run ${v##*:}/vanilla$h --workdir=$R/${v%%:*} --schedule=vanilla --h_exec=$h; done
done
for seed in 2027 2028 2029; do
  W=$R/staircase-$seed; d=staircase-$seed
  until grep -q "final:" $R/staircase-$seed.log 2>/dev/null; do sleep 30; done
  for h in 10 20; do run $d/staircase$h --workdir=$W --schedule=staircase --h_exec=$h; done
  run $d/vanilla10_1step --workdir=$W --schedule=vanilla --h_exec=10 --n_steps=1 --label="vanilla(10) sampler, 1 step"
done
echo finished
