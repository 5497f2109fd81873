#!/usr/bin/env bash
# A/B of two florarch binaries on the same inputs, rounds alternated (odd rounds the old
# binary first, even rounds the new): wall seconds and peak RSS (MiB) of `ingest e57`
# (make_big_e57.py, 20 M records in 3 scans) and `ingest sensors` (make_big_csv.py, 5 M rows).
# Used to check that a redesign keeps each figure within 5 %. A run that fails (an exit
# status other than 0, or 1 for records quarantined) fails the script: a crash is not fast.
#   bash benches/ab.sh OLD_BINARY NEW_BINARY [ROUNDS] [WORK_DIR]
set -euo pipefail
old=$1 new=$2 rounds=${3:-4} work=${4:-/tmp/florarch-ab}
tools=$(cd "$(dirname "$0")/../tests/tools" && pwd)
py=${FLORARCH_PEERS_PYTHON:-$(bash "$tools/venv.sh" "$tools/requirements-peers.txt" | tail -n 1)}
mkdir -p "$work" && cd "$work"
[ -f big.e57 ] || "$py" "$tools/make_big_e57.py" big.e57 --points 20000000 --scans 3 --seed 7 --chunk 100000 >/dev/null
[ -f big.csv ] || "$py" "$tools/make_big_csv.py" big.csv --rows 5000000 >/dev/null
echo "round binary workload seconds peak_mib"
for round in $(seq "$rounds"); do
  order="old new"; [ $((round % 2)) = 0 ] && order="new old"
  for b in $order; do
    bin=$old; [ $b = new ] && bin=$new
    for w in e57 csv; do
      rm -rf "arch-$b-$w"; "$bin" init --archive "arch-$b-$w" >/dev/null
      if [ $w = e57 ]; then args=(ingest e57 big.e57 --site s --timestep 0)
      else args=(ingest sensors big.csv --kind ultrasonic --device pi); fi
      s=$(date +%s.%N)
      status=0
      /usr/bin/time -f "%M" -o rss.txt "$bin" --archive "arch-$b-$w" "${args[@]}" >run.out 2>run.err || status=$?
      e=$(date +%s.%N)
      if [ "$status" -gt 1 ]; then
        echo "round $round: $bin ${args[*]} failed with status $status:" >&2
        tail -n 20 run.err >&2
        exit 1
      fi
      echo "$round $b $w $(echo "$e - $s" | bc) $(( $(tail -n 1 rss.txt) / 1024 ))"
    done
  done
done
