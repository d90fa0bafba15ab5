#!/usr/bin/env bash
# Eleventh session: both of the paper's LaWAM arms start from one pretrained non-streaming
# checkpoint (appendix "LaWAM": "Both variants initialise from the same pretrained non-streaming
# checkpoint"); ours started both from scratch (only the encoder, predictor and latent teacher
# pretrained). Here both start from runs/diag/train-vanilla (the one-task recipe's vanilla, 3000
# steps, training seed 2026) with --init_from (its latest step): the staircase fine-tuned 1000
# steps and vanilla 2500 (the paper's 10k : 25k), fresh warm-up and cosine, batch 16, seed 2026.
# Then the same 50 test episodes as results/sampler_cpu: the staircase at H_exec 50, 20 and 10,
# vanilla at 10 and 50, and the source checkpoint itself under Algorithm 1 (step0/).
set -e
cd /work/main
PY=.venv/bin/python
R=runs/diag
O=results/finetune_cpu
until grep -q finished runs/budget.log 2>/dev/null; do sleep 30; done  # one job at a time on 2 cores
common="--preset=small --data=$R/data --init_from=$R/train-vanilla --batch_size=16 --eval_every=100 --save_every=100 --seed=2026"
train() { grep -q "final:" $R/$1.log 2>/dev/null || $PY -m experiments.train $common "${@:2}" --workdir=$R/$1 > $R/$1.log 2>&1; }
train ft-staircase --schedule=staircase --steps=1000
train ft-vanilla --schedule=vanilla --steps=2500
ev="--episodes_per_task=50 --which=best --nobench"
run() { local out=$O/$1.json; shift; [ -e $out ] || $PY -m experiments.eval $ev "$@" --out=$out; }
mkdir -p $O/staircase $O/vanilla $O/step0
# Step 0 of the fine-tune: the source vanilla checkpoint run with Algorithm 1 as it is (its
# staircase validation readout MSE is 0.039 before any streaming training, the from-scratch
# staircase's best is 0.037).
run step0/staircase --workdir=$R/train-vanilla --schedule=staircase
run step0/staircase_h10 --workdir=$R/train-vanilla --schedule=staircase --h_exec=10
run staircase/staircase --workdir=$R/ft-staircase --schedule=staircase
run staircase/staircase_h10 --workdir=$R/ft-staircase --schedule=staircase --h_exec=10
run staircase/staircase_h20 --workdir=$R/ft-staircase --schedule=staircase --h_exec=20
run vanilla/vanilla10 --workdir=$R/ft-vanilla --schedule=vanilla --h_exec=10
run vanilla/vanilla50 --workdir=$R/ft-vanilla --schedule=vanilla --h_exec=50
echo finished
