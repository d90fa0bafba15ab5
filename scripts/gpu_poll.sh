#!/usr/bin/env bash
# On the device: scripts/gpu_poll.sh LIMIT copies a daemonised gpu_pipeline.sh's log (/tmp/g/pipe.log) and its
# small outputs (packed here from /tmp/p/root, so a sweep cut mid-stage still brings back what it wrote) to $OUT every 10 s until /tmp/g/done or LIMIT s. Launch: see BUILD_NOTES "GPU runs".
lim=${1:-560}; t0=$(date +%s)
while :; do
  cp /tmp/g/pipe.log "$OUT/" 2>/dev/null
  [ -d /tmp/p/root ] && bash "${BASH_SOURCE%/*}/pack_small.sh" /tmp/p/root /tmp/g/live.tgz && cp /tmp/g/live.tgz "$OUT/"
  # live.log: the running bench's log, so a ladder cut mid-preset still returns its finished rungs
  for f in /tmp/g/run/*.tgz /tmp/g/run/live.log; do [ -e "$f" ] && cp "$f" "$OUT/"; done
  [ -e /tmp/g/done ] && break
  [ $(( $(date +%s) - t0 )) -ge "$lim" ] && break
  sleep 10
done
tail -n 40 /tmp/g/pipe.log
