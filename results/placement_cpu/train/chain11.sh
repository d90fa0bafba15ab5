#!/usr/bin/env bash
# Twenty-sixth session: DAgger with chunk targets. Beta-0 DAgger's per-step labels along the
# policy's path collapsed the staircase to 0% whoever labelled (chain7.sh, chain10.sh): a chunk
# executes a window of them open loop, and there they over-correct. Here the staircase drives each
# of EPISODES episodes up to a step of TAKEOVER (10, 20, ..., 80: episode e at the e-th, cyclically),
# the reactive expert (a function of the state) finishes it alone, and only the expert's part is
# kept (experiments.dagger --takeover): every window of it is what the expert ran, from a state the
# policy reached. The control is the same collection with --takeover=0: the expert's own episodes
# on the same keys (as many new demonstrations, no policy state). Each continues ft-staircase STEPS
# steps on the union with the demonstrations; all scored with and without the refresh and at
# H_exec 10 on chain10.sh's 50 test episodes, against the checkpoint they continue (base11). The recipe (data, pretraining, vanilla, streaming) is
# chain10.sh's, rebuilt where missing. ARMS="name:steps ..." runs other arms on the same base
# (twenty-seventh session: ARMS="early:10,20,30,40 late:50,60,70,80"); COLLECT_SEED=s collects on
# other episode keys (experiments.dagger --seed). Into results/placement_cpu/reactive/dartN[/seedS].
# INIT=L (twenty-eighth session): the demonstrations start from robot_init perturbations at level L
# (up to 8 / 6 / 5 cm and 0.6 rad at 3), a recipe of its own (dartN_initL); tests stay at home.
# TASK=t[,t2...] (twenty-ninth session): the recipe on other spatial tasks, jointly (runs/placement/
# <t+t2>/reactiveN, results/placement_cpu/<t+t2>/dartN), with vanilla(10) and (50) of train-vanilla in base11;
# ARMS=none stops after base11 (at base holding the refresh cost the middle-cube placements 54
# points and the other eight tasks 2.5).
set -e
cd "$(dirname "$0")/../../.."
PY=${PY:-.venv/bin/python}
NOISE=${NOISE:-0.3} SEED=${SEED:-2026} STEPS=${STEPS:-500} EPISODES=${EPISODES:-32}
TAKEOVER=${TAKEOVER:-10,20,30,40,50,60,70,80}
INIT=${INIT:-} init_flags=
TASK=${TASK:-left_cube_to_bowl}
D=runs/placement/reactive$NOISE O=results/placement_cpu/reactive/dart$NOISE
[ "$TASK" = left_cube_to_bowl ] || { D=runs/placement/${TASK//,/+}/reactive$NOISE O=results/placement_cpu/${TASK//,/+}/dart$NOISE; }
[ -n "$INIT" ] && { D=${D}_init$INIT O=${O}_init$INIT init_flags="--perturbation=robot_init --level=$INIT"; }
R=$D
[ "$SEED" = 2026 ] || { R=$D/seed$SEED O=$O/seed$SEED; }
mkdir -p $R $O
common="--preset=small --batch_size=16 --eval_every=100 --save_every=100 --seed=$SEED"
train() { grep -q "final:" $R/$1.log 2>/dev/null || $PY -m experiments.train $common "${@:2}" --workdir=$R/$1 > $R/$1.log 2>&1; }
[ -e $D/data/meta.json ] || $PY -m experiments.gen_data --suite=spatial --tasks=$TASK \
  --episodes_per_task=32 --exec_noise=$NOISE --expert=reactive $init_flags --out=$D/data > $D/gen_data.log 2>&1
[ -e $D/pretrain.done ] || { $PY -m experiments.pretrain --preset=small --steps=300 --data=$D/data \
  --workdir=$D/pretrain > $D/pretrain.log 2>&1 && touch $D/pretrain.done; }
train train-vanilla --data=$D/data --pretrained=$D/pretrain --schedule=vanilla --steps=3000
train ft-staircase --data=$D/data --init_from=$R/train-vanilla --schedule=staircase --steps=1000
sw="--groups=staircase,refresh --staircase_h_exec=10 --episodes_per_task=50 --nobench"
# base11: ft-staircase as rebuilt here, swept again (a rebuild on this CPU matched chain10.sh's to
# ~1e-5 in the losses, not bit for bit, so the arms are compared with the checkpoint they continue)
[ -e $O/base11/staircase.json ] || $PY -m experiments.sweep --workdir=$R/ft-staircase $sw --which=best \
  --out=$O/base11 > $R/base11.sweep.log 2>&1
[ "$TASK" = left_cube_to_bowl ] || [ -e $O/base11/vanilla_h50.json ] || $PY -m experiments.sweep \
  --workdir=$R/train-vanilla --vanilla_workdir=$R/train-vanilla --groups=vanilla --vanilla_h_exec=10,50 \
  --episodes_per_task=50 --nobench --which=best --out=$O/base11 > $R/base11.vanilla.log 2>&1
[ "${ARMS:-}" = none ] && { echo finished; exit 0; }
for arm in ${ARMS:-takeover:$TAKEOVER expertown:0}; do
  A=${arm%%:*} T=${arm#*:}
  $PY -m experiments.dagger --workdir=$R/ft-staircase --data=$D/data --beta=0 --episodes_per_task=$EPISODES \
    --labeller=reactive --takeover=$T --seed=${COLLECT_SEED:-0} --out=$R/$A-data > $R/$A-data.log 2>&1
  train ft-staircase-$A --data=$R/$A-data --init_from=$R/ft-staircase --schedule=staircase --steps=$STEPS
  [ -e $O/$A/staircase.json ] || $PY -m experiments.sweep --workdir=$R/ft-staircase-$A $sw --which=latest \
    --out=$O/$A > $R/$A.sweep.log 2>&1
  cp $R/$A-data/meta.json $O/${A}_data_meta.json
  mkdir -p $O/train/ft-staircase-$A && cp $R/ft-staircase-$A/{best.json,config.json,flops.json,metrics.jsonl,norm.json} \
    $O/train/ft-staircase-$A/ 2>/dev/null || true
done
echo finished
