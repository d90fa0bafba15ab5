#!/usr/bin/env bash
# Fourteenth session: the paper's K x G sweep (Sec. "Choice of denoising steps and sub-chunk size":
# G in {3,5,10,15,20} at K=5, K in {3,5,7,10} at G=10, H = K*G) on the one-task CPU recipe (small
# preset, batch 16, runs/diag's data and pretrain, seed 2026, 2000 steps, as runs/diag/train-
# staircase, which is K=5, G=10). The episodes are 31-34 control steps, so chunks of H >= 30 span
# most of one (K=7: one backbone call an episode). K=5, G=5 was trained in the ninth session
# (results/dense_cpu, its runs gone): its result is copied in. Then every checkpoint's staircase at
# its last step, the same 50 test episodes each (experiments.sweep --groups=kg). The predictor and
# the latent teacher are pretrained for one K, so K=3 and K=7 get their own pretraining (runs/diag/
# pretrain's flags: 300 steps, batch 16, seed 0).
set -e
cd /work/main
PY=.venv/bin/python
R=runs/kg
O=results/kg_cpu
mkdir -p $R $O
common="--preset=small --data=runs/diag/data --batch_size=16 --eval_every=500 --save_every=500 --seed=2026 --schedule=staircase --steps=2000"
pre() { [ -e $R/pretrain-K$1/checkpoints/300 ] || $PY -m experiments.pretrain --preset=small --override=K=$1 --override=H=$2 \
  --data=runs/diag/data --workdir=$R/pretrain-K$1 --steps=300 --batch_size=16 --save_every=200 \
  --log_every=20 --seed=0 > $R/pretrain-K$1.log 2>&1; }
train() { grep -q "final:" $R/$1.log 2>/dev/null || $PY -m experiments.train $common "${@:2}" --workdir=$R/$1 > $R/$1.log 2>&1; }
pre 3 30; train K3G10 --override=K=3 --override=H=30 --pretrained=$R/pretrain-K3
train K5G3 --override=G=3 --override=H=15 --pretrained=runs/diag/pretrain
pre 7 70; train K7G10 --override=K=7 --override=H=70 --pretrained=$R/pretrain-K7
$PY -m experiments.sweep --workdir=runs/diag/train-staircase --groups=kg \
  --workdirs=K3G10=$R/K3G10,K5G3=$R/K5G3,K5G10=runs/diag/train-staircase,K7G10=$R/K7G10 \
  --episodes_per_task=50 --which=latest --nobench --out=$O
cp results/dense_cpu/none/staircase.json $O/staircase_K5G5.json
$PY -m experiments.report --results=$O --out=$O/report
echo finished
