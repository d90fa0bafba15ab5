#!/usr/bin/env bash
# Twenty-fifth session: the copycat test at beta = 0 with a labeller whose action is a function of
# the state (envs/reactive.py). The script's beta = 0 labels contradicted what ran and collapsed
# training (chain7.sh); self-imitation kept the refresh's cost. Here the whole recipe is rebuilt on
# the reactive expert's own DART demonstrations (same task, keys, noise and budgets as chain3.sh /
# chain6.sh), the staircase drives 32 episodes alone (beta 0) while the reactive controller labels
# every state, and the staircase continues STEPS steps on the union (DAgger's rule: every stable
# episode, failures too). Scored with and without the refresh against the same checkpoint before
# it (base), on the same 50 test episodes. Into results/placement_cpu/reactive/dartN[/seedS].
set -e
cd "$(dirname "$0")/../../.."
PY=${PY:-.venv/bin/python}
NOISE=${NOISE:-0.3} SEED=${SEED:-2026} STEPS=${STEPS:-500} EPISODES=${EPISODES:-32} KEEP=${KEEP:-all}
D=runs/placement/reactive$NOISE O=results/placement_cpu/reactive/dart$NOISE R=$D
[ "$SEED" = 2026 ] || { R=$D/seed$SEED O=$O/seed$SEED; }
mkdir -p $R $O
common="--preset=small --batch_size=16 --eval_every=100 --save_every=100 --seed=$SEED"
train() { grep -q "final:" $R/$1.log 2>/dev/null || $PY -m experiments.train $common "${@:2}" --workdir=$R/$1 > $R/$1.log 2>&1; }
[ -e $D/data/meta.json ] || $PY -m experiments.gen_data --suite=spatial --tasks=left_cube_to_bowl \
  --episodes_per_task=32 --exec_noise=$NOISE --expert=reactive --out=$D/data > $D/gen_data.log 2>&1
[ -e $D/pretrain.done ] || { $PY -m experiments.pretrain --preset=small --steps=300 --data=$D/data \
  --workdir=$D/pretrain > $D/pretrain.log 2>&1 && touch $D/pretrain.done; }
train train-vanilla --data=$D/data --pretrained=$D/pretrain --schedule=vanilla --steps=3000
train ft-staircase --data=$D/data --init_from=$R/train-vanilla --schedule=staircase --steps=1000
sw="--groups=staircase,refresh --staircase_h_exec=10 --episodes_per_task=50 --nobench"
[ -e $O/base/staircase.json ] || $PY -m experiments.sweep --workdir=$R/ft-staircase $sw --which=best \
  --out=$O/base > $R/base.sweep.log 2>&1
A=dagger0$KEEP
$PY -m experiments.dagger --workdir=$R/ft-staircase --data=$D/data --beta=0 --episodes_per_task=$EPISODES \
  --labeller=reactive --keep=$KEEP --seed=0 --out=$R/$A-data > $R/$A-data.log 2>&1
train ft-staircase-$A --data=$R/$A-data --init_from=$R/ft-staircase --schedule=staircase --steps=$STEPS
[ -e $O/$A/staircase.json ] || $PY -m experiments.sweep --workdir=$R/ft-staircase-$A $sw --which=latest \
  --out=$O/$A > $R/$A.sweep.log 2>&1
cp $D/data/meta.json $O/data_meta.json
cp $R/$A-data/meta.json $O/${A}_data_meta.json
for w in train-vanilla ft-staircase ft-staircase-$A; do
  mkdir -p $O/train/$w && cp $R/$w/{best.json,config.json,flops.json,metrics.jsonl,norm.json} $O/train/$w/ 2>/dev/null || true
done
echo finished
