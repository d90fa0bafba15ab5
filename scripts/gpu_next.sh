#!/usr/bin/env bash
# scripts/gpu_next.sh LEFT: a lease's first call, on the device. LEFT is the device seconds `status`
# reported before the call less ~200 s for the machine's start (the forty-ninth session's start
# took ~180 s of device time before the command ran). It launches, as a daemon that outlives the
# call, BUILD_NOTES Known gaps item 1's converse test (four suites at the spatial-only exposure;
# ~16.5 min on an H200, ~24 on an H100) when this card can finish it in LEFT, else the pi05-3.5b
# and flower-1.0b ladders (gpu_measure.sh ladders, ~16 min; their split rungs alone, ~11 min, when
# LEFT is under 1000 s), then polls as gpu_poll.sh does. Later calls run `bash scripts/gpu_poll.sh
# 560` alone. PLAN=converse|ladders overrides the choice.
set -u
left=${1:?usage: scripts/gpu_next.sh LEFT_SECONDS}
here=${BASH_SOURCE%/*}
card=$(nvidia-smi --query-gpu=name --format=csv,noheader | head -n 1)
case $card in *H200*) need=1100 ;; *) need=1600 ;; esac
plan=${PLAN:-$([ "$left" -ge "$need" ] && echo converse || echo ladders)}
echo "card: $card; left: $left s; the converse test needs $need s here; plan: $plan"
mkdir -p /tmp/g /tmp/p/root/logs /tmp/g/run
case $plan in
  converse)
    setsid nohup bash -c "SUITE=all EVAL_SUITES=spatial PRETRAIN_STEPS=4800 VANILLA_STEPS=6400 FT_STEPS=3200 \
      STAIRCASE_H=40 DYNAMIC=0 LATENCY=0 CEIL=0 SPEED=0 NONE=0 FINETUNE=1 STAIRCASE_STEPS=0 FIRST_GROUPS=none \
      FT_GROUPS=staircase,refresh FT_VANILLA=0 ALG1=0 ONE_STEP=0 FT_ONE_STEP=0 FT_PROBE=0 \
      bash $here/gpu_pipeline.sh /tmp/p/root; touch /tmp/g/done" > /tmp/g/pipe.log 2>&1 < /dev/null & ;;
  ladders)
    # Under ~1000 s the four rungs of both presets (~810 s) would not finish: the split rungs alone.
    rungs=$([ "$left" -lt 1000 ] && echo split || echo split,fused); echo "ladder rungs: $rungs"
    setsid nohup bash -c "RUNGS=$rungs bash $here/gpu_measure.sh ladders /tmp/g/run; touch /tmp/g/done" \
      > /tmp/g/pipe.log 2>&1 < /dev/null & ;;
  *) echo "PLAN must be converse or ladders, got $plan" >&2; exit 2 ;;
esac
sleep 2
bash "$here/gpu_poll.sh" 560
