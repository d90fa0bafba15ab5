#!/usr/bin/env bash
# Twenty-second session: the copycat test, state form (DAgger). The jitter test (chain5.sh) ruled
# out timing; what the refresh may still copy is the demonstration's state. Test: let the
# streaming-trained staircase drive the env with the scripted expert labelling every state and a
# beta = 0.5 per-step mixture executing the label (experiments.dagger), then continue the
# staircase STEPS steps on the union of the demonstrations and those episodes, against a control
# continued the same STEPS steps on the demonstrations alone. Both are scored at their last step
# (their validation windows differ), with and without the refresh, on the same test episodes.
# Into results/placement_cpu/dagger/dartN[/seedS]; needs chain3.sh's data, vanilla and
# ft-staircase for (NOISE, SEED) and rebuilds them if missing (CPU training is not bit-reproducible
# across processes, so the rebuilt ft-staircase is evaluated again here as the baseline).
set -e
cd "$(dirname "$0")/../../.."
PY=${PY:-.venv/bin/python}
NOISE=${NOISE:-0.3} SEED=${SEED:-2026} BETA=${BETA:-0.5} STEPS=${STEPS:-500}
D=runs/placement/dart$NOISE O=results/placement_cpu/dagger/dart$NOISE R=$D
[ "$SEED" = 2026 ] || { R=$D/seed$SEED O=$O/seed$SEED; }
mkdir -p $R $O
common="--preset=small --batch_size=16 --eval_every=100 --save_every=100 --seed=$SEED"
train() { grep -q "final:" $R/$1.log 2>/dev/null || $PY -m experiments.train $common "${@:2}" --workdir=$R/$1 > $R/$1.log 2>&1; }
if [ ! -e $D/data/meta.json ] || ! grep -q "final:" $R/ft-staircase.log 2>/dev/null; then
  [ -e $D/data/meta.json ] || $PY -m experiments.gen_data --suite=spatial --tasks=left_cube_to_bowl \
    --episodes_per_task=32 --exec_noise=$NOISE --out=$D/data > $D/gen_data.log 2>&1
  [ -e $D/pretrain.done ] || { $PY -m experiments.pretrain --preset=small --steps=300 --data=$D/data \
    --workdir=$D/pretrain > $D/pretrain.log 2>&1 && touch $D/pretrain.done; }
  train train-vanilla --data=$D/data --pretrained=$D/pretrain --schedule=vanilla --steps=3000
  train ft-staircase --data=$D/data --init_from=$R/train-vanilla --schedule=staircase --steps=1000
fi
sw="--groups=staircase,refresh --staircase_h_exec=10 --episodes_per_task=50 --nobench"
[ -e $O/base/staircase.json ] || $PY -m experiments.sweep --workdir=$R/ft-staircase $sw --which=best \
  --out=$O/base > $R/dagger-base.log 2>&1
$PY -m experiments.dagger --workdir=$R/ft-staircase --data=$D/data --beta=$BETA --episodes_per_task=32 \
  --seed=0 --out=$R/dagger-data > $R/dagger-data.log 2>&1
train ft-staircase-dagger --data=$R/dagger-data --init_from=$R/ft-staircase --schedule=staircase --steps=$STEPS
train ft-staircase-more --data=$D/data --init_from=$R/ft-staircase --schedule=staircase --steps=$STEPS
for w in dagger more; do
  [ -e $O/$w/staircase.json ] || $PY -m experiments.sweep --workdir=$R/ft-staircase-$w $sw --which=latest \
    --out=$O/$w > $R/dagger-$w.sweep.log 2>&1
done
cp $R/dagger-data/meta.json $O/dagger_data_meta.json
echo finished
