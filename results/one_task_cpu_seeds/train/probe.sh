#!/usr/bin/env bash
# The refresh probe (ninth session) on every staircase checkpoint of the one-task CPU study: the
# readout error per sub-chunk on the training data's validation windows (steps inside the episode only),
# with the refresh and held; then the displaced-demonstration staircase on its own data.
set -e
cd /work/main
.venv/bin/python -m experiments.refresh_probe --batches=8 --batch_size=64 \
  --workdirs=lawam-2026=runs/diag/train-staircase-fix,lawam-2027=runs/seed2/lawam-staircase,lawam-2028=runs/seed3/staircase-2028,lawam-2029=runs/seed3/staircase-2029,flower-2026=runs/flower_cpu/train-staircase,flower-2027=runs/seed2/flower-staircase \
  --out=results/one_task_cpu_seeds/refresh_probe.json
.venv/bin/python -m experiments.refresh_probe --batches=8 --batch_size=64 --workdirs=displace-2026=runs/displace/staircase --out=results/displace_cpu/refresh_probe.json
