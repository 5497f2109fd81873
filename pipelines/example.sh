#!/usr/bin/env bash
# The main job over the project's own fixtures: `florarch run pipelines/example.toml` (which
# creates ./archive on first use and ingests what is new), then one query's result.
# Running it again ingests nothing: every file is already in the archive.
set -euo pipefail
cd "$(dirname "$0")/.."
florarch() { cargo run --quiet --bin florarch -- "$@"; }

# Exit 1 means some records were quarantined (the rest committed): expected here, as the
# fixtures hold a repeated header and a truncated last line on purpose.
status=0
florarch run pipelines/example.toml || status=$?
if [ "$status" -gt 1 ]; then exit "$status"; fi

echo
echo "== readings per kind and quantity (flagged = quality flags set; see florarch schema sensor_readings)"
florarch query \
  "SELECT kind, quantity, unit, count(*) AS readings, sum(CASE WHEN quality = 0 THEN 0 ELSE 1 END) AS flagged,
          round(avg(CASE WHEN quality = 0 THEN value END), 2) AS mean_valid
   FROM sensor_readings GROUP BY kind, quantity, unit ORDER BY kind, quantity"
