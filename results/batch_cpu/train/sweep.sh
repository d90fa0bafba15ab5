#!/usr/bin/env bash
# Thirteenth session: success rate against training steps at batch 4 and 16 (the paper's
# "Training efficiency" figure), on the one-task recipe of results/sampler_cpu (runs/diag's data and
# pretrain: spatial/lift_left_cube, 50 demos, small preset, seed 2026). Each run is trained milestone
# by milestone on one cosine horizon and both objectives are evaluated closed loop at every
# milestone (50 test episodes, staircase at H_exec 50, vanilla at 10 and 50, 5 Euler steps).
set -e
cd /work/main
PY=.venv/bin/python
common="--data=runs/diag/data --pretrained=runs/diag/pretrain --preset=small --seed=2026"
$PY -m experiments.convergence $common --steps=2000 --batch_sizes=4,16 --eval_every=100 \
  --sr_steps=500,1000,2000 --root=runs/bsweep
$PY -m experiments.convergence $common --steps=6000 --batch_sizes=4 --eval_every=200 \
  --sr_steps=2000,4000,6000 --root=runs/bsweep6k
$PY -m experiments.convergence $common --seed=2027 --steps=6000 --batch_sizes=4 --eval_every=200 \
  --sr_steps=4000,6000 --root=runs/bsweep6k-s2027  # a second training seed of the batch-4 recipe
# The committed copies (metrics, configs, FLOPs, milestone results; no checkpoints), re-reported
# where they lie so that sr.json's sources name committed files.
for pair in bsweep:steps2000 bsweep6k:b4_steps6000 bsweep6k-s2027:b4_steps6000_seed2027; do
  src=runs/${pair%%:*} dst=results/batch_cpu/${pair##*:}
  mkdir -p $dst
  for w in $src/vanilla-b* $src/staircase-b*; do
    mkdir -p $dst/$(basename $w)
    cp $w/config.json $w/metrics.jsonl $w/flops.json $w/best.json $dst/$(basename $w)/
  done
  cp -r $src/sr $dst/
  $PY -m experiments.convergence --stages=report --root=$dst
done
# Batch 16 at 4000 steps (each on its own 4000-step cosine): the streaming run is
# runs/diag/staircase-4000 (results/budget_cpu/train/chain.sh, evaluated there); vanilla trained the
# same way, then evaluated at H_exec 10 and 50.
$PY -m experiments.train --preset=small --schedule=vanilla --data=runs/diag/data \
  --pretrained=runs/diag/pretrain --batch_size=16 --seed=2026 --steps=4000 --eval_every=500 \
  --save_every=500 --workdir=runs/diag/vanilla-4000
$PY -m experiments.sweep --workdir=runs/diag/vanilla-4000 --vanilla_workdir=runs/diag/vanilla-4000 \
  --groups=vanilla --vanilla_h_exec=10,50 --episodes_per_task=50 --which=latest --nobench \
  --out=runs/diag/vanilla-4000-eval
D=results/batch_cpu/b16_steps4000
mkdir -p $D/vanilla-b16 $D/staircase-b16 $D/sr/b16/step4000
for pair in vanilla-4000:vanilla-b16 staircase-4000:staircase-b16; do
  cp runs/diag/${pair%%:*}/{config.json,metrics.jsonl,flops.json,best.json} $D/${pair##*:}/
done
cp results/budget_cpu/staircase-4000/staircase.json runs/diag/vanilla-4000-eval/vanilla_h{10,50}.json \
  $D/sr/b16/step4000/
$PY -m experiments.convergence --stages=report --root=$D
# summary.json's convergence_b4 / _b16 (the other keys unchanged):
$PY -m experiments.report --results=results/batch_cpu --out=results/batch_cpu/report \
  --summary=results/summary.json --summary_results=results/base_h200_static_s12,results/budget_cpu,results/base_h200_static,results/base_h200_matched,results/one_task_cpu,results/one_task_cpu_seeds \
  --summary_convergence=results/batch_cpu/b4_steps6000/sr.json,results/batch_cpu/b4_steps6000_seed2027/sr.json,results/batch_cpu/b16_steps4000/sr.json,results/batch_cpu/steps2000/sr.json
