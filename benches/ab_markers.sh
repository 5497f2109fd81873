#!/usr/bin/env bash
# A/B of two florarch binaries on `ingest markers` of the markers benchmark's frame sets
# (made by `cargo bench --bench markers` in $TMPDIR/florarch-bench-markers), rounds
# alternated: wall seconds per ingest. A redesign's check that the figure stays within 5 %.
#   bash benches/ab_markers.sh OLD_BINARY NEW_BINARY [ROUNDS]
set -euo pipefail
old=$1 new=$2 rounds=${3:-5}
frames=${TMPDIR:-/tmp}/florarch-bench-markers
work=$(mktemp -d)
echo "round binary set seconds"
for set in 720p_JPEG 1080p_PNG; do
  d=$frames/$set
  [ -d "$d" ] || { echo "$d: run cargo bench --bench markers first" >&2; exit 2; }
  for round in $(seq "$rounds"); do
    for b in old new; do
      bin=$old; [ $b = new ] && bin=$new
      rm -rf "$work/arch"; "$bin" --archive "$work/arch" init >/dev/null
      s=$(date +%s.%N)
      "$bin" --archive "$work/arch" ingest markers "$d" --sequence s --force-log "$d/force.csv" \
        --fps 5 --start-offset 2.37 >/dev/null 2>&1 || true
      e=$(date +%s.%N)
      echo "$round $b $set $(echo "$e - $s" | bc)"
    done
  done
done
rm -rf "$work"
