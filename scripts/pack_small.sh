#!/usr/bin/env bash
# pack_small.sh DIR TGZ: DIR's small outputs (JSON, JSONL, logs, text, PNG; never checkpoints) into
# TGZ, written under a temporary name and renamed, so a reader never sees a torn archive.
set -u
dir=$1; dest=$(cd "$(dirname "$2")" && pwd)/$(basename "$2")  # absolute: the pack runs inside DIR
(cd "$dir" && find . \( -name '*.json' -o -name '*.jsonl' -o -name '*.log' -o -name '*.txt' -o -name '*.png' \) \
   -not -path '*/checkpoints/*' | tar -czf "$dest.tmp" -T - 2>/dev/null) && mv "$dest.tmp" "$dest"
