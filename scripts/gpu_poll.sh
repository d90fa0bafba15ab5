#!/usr/bin/env bash
# On the device: scripts/gpu_poll.sh LIMIT copies a daemonised gpu_pipeline.sh's log (/tmp/g/pipe.log) and its
# small outputs (packed here from /tmp/p/root, so a sweep cut mid-stage still brings back what it wrote) to $OUT every 10 s until /tmp/g/done or LIMIT s. Launch: see BUILD_NOTES "GPU runs".
lim=${1:-560}; t0=$(date +%s)
while :; do
  cp /tmp/g/pipe.log "$OUT/" 2>/dev/null
  if [ -d /tmp/p/root ]; then
    (cd /tmp/p/root && find . \( -name '*.json' -o -name '*.jsonl' -o -name '*.log' -o -name '*.txt' -o -name '*.png' \) \
       -not -path '*/checkpoints/*' | tar -czf /tmp/g/live.tgz.tmp -T - 2>/dev/null && mv /tmp/g/live.tgz.tmp "$OUT/live.tgz")
  fi
  for f in /tmp/g/run/*.tgz; do [ -e "$f" ] && cp "$f" "$OUT/"; done
  [ -e /tmp/g/done ] && break
  [ $(( $(date +%s) - t0 )) -ge "$lim" ] && break
  sleep 10
done
tail -n 40 /tmp/g/pipe.log
