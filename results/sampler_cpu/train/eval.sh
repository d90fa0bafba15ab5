#!/usr/bin/env bash
# Tenth session: is the staircase's one-pass first sub-chunk what keeps it at vanilla(50) on the
# one-task study? Closed loop, the same 50 test episodes each: the staircase checkpoint under
# Algorithm 1 and sampled the vanilla way (10 Euler steps, H_exec 10 and 50); the vanilla checkpoint
# at H_exec 10 and 50 with 10 Euler steps and with 1 (a one-pass chunk, what the staircase emits
# for each chunk's first sub-chunk); the staircase checkpoint also with 5 steps (its trained grid). Then the offline probe on both checkpoints.
set -e
cd /work/main
PY=.venv/bin/python
R=runs/diag
O=results/sampler_cpu
ev="--episodes_per_task=50 --which=best --nobench"
until grep -q "final:" $R/staircase.log 2>/dev/null; do sleep 30; done
run() { local out=$O/$1.json; shift; [ -e $out ] || $PY -m experiments.eval $ev "$@" --out=$out; }
mkdir -p $O/staircase $O/vanilla
run staircase/staircase --workdir=$R/train-staircase --schedule=staircase
run staircase/staircase_norefresh --workdir=$R/train-staircase --schedule=staircase --norefresh
run staircase/vanilla10 --workdir=$R/train-staircase --schedule=vanilla --h_exec=10 --label="vanilla(10) sampler"
run staircase/vanilla50 --workdir=$R/train-staircase --schedule=vanilla --h_exec=50 --label="vanilla(50) sampler"
# 5 Euler steps query tau = 0, 0.2, ..., 0.8: the only flow times the streaming objective trains
run staircase/vanilla10_5step --workdir=$R/train-staircase --schedule=vanilla --h_exec=10 --n_steps=5 --label="vanilla(10) sampler, 5 steps"
run staircase/vanilla50_5step --workdir=$R/train-staircase --schedule=vanilla --h_exec=50 --n_steps=5 --label="vanilla(50) sampler, 5 steps"
until grep -q "final:" $R/vanilla.log 2>/dev/null; do sleep 30; done
run vanilla/vanilla10 --workdir=$R/train-vanilla --schedule=vanilla --h_exec=10
run vanilla/vanilla10_1step --workdir=$R/train-vanilla --schedule=vanilla --h_exec=10 --n_steps=1 --label="vanilla(10), 1 step"
run vanilla/vanilla10_5step --workdir=$R/train-vanilla --schedule=vanilla --h_exec=10 --n_steps=5 --label="vanilla(10), 5 steps"
run vanilla/vanilla50 --workdir=$R/train-vanilla --schedule=vanilla --h_exec=50
run vanilla/vanilla50_1step --workdir=$R/train-vanilla --schedule=vanilla --h_exec=50 --n_steps=1 --label="vanilla(50), 1 step"
$PY -m experiments.refresh_probe --workdirs=staircase=$R/train-staircase,vanilla=$R/train-vanilla \
  --vanilla_steps=1,2,5,10 --out=$O/probe.json
echo finished
