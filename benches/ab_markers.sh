#!/usr/bin/env bash
# A/B of two florarch binaries on `ingest markers` of the markers benchmark's frame sets
# (made by `cargo bench --bench markers` in $TMPDIR/florarch-bench-markers), rounds
# alternated (odd rounds the old binary first, even rounds the new): wall seconds per ingest.
# A redesign's check that the figure stays within 5 %. A run that fails (an exit status
# other than 0, or 1 for frames quarantined) fails the script.
#   bash benches/ab_markers.sh OLD_BINARY NEW_BINARY [ROUNDS]
set -euo pipefail
old=$1 new=$2 rounds=${3:-5}
frames=${TMPDIR:-/tmp}/florarch-bench-markers
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
echo "round binary set seconds"
for set in 720p_JPEG 1080p_PNG; do
  d=$frames/$set
  [ -d "$d" ] || { echo "$d: run cargo bench --bench markers first" >&2; exit 2; }
  for round in $(seq "$rounds"); do
    order="old new"; [ $((round % 2)) = 0 ] && order="new old"
    for b in $order; do
      bin=$old; [ $b = new ] && bin=$new
      rm -rf "$work/arch"; "$bin" --archive "$work/arch" init >/dev/null
      s=$(date +%s.%N)
      status=0
      "$bin" --archive "$work/arch" ingest markers "$d" --sequence s --force-log "$d/force.csv" \
        --fps 5 --start-offset 2.37 >"$work/run.out" 2>"$work/run.err" || status=$?
      e=$(date +%s.%N)
      if [ "$status" -gt 1 ]; then
        echo "round $round: $bin ingest markers $d failed with status $status:" >&2
        tail -n 20 "$work/run.err" >&2
        exit 1
      fi
      echo "$round $b $set $(echo "$e - $s" | bc)"
    done
  done
done
