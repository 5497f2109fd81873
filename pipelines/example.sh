#!/usr/bin/env bash
# The main job over the project's own fixtures: create ./archive (or reuse it), ingest the
# HC-SR04 ultrasonic logs, and print the archive log and one query's result.
# Running it again is a no-op ingest (every file is already in the archive).
# Until `florarch run pipelines/*.toml` exists (issue 6), this script is the pipeline.
set -euo pipefail
cd "$(dirname "$0")/.."
florarch() { cargo run --quiet --bin florarch -- "$@"; }
ARCHIVE=${FLORARCH_ARCHIVE:-archive}

florarch init --archive "$ARCHIVE"
# Exit 1 means some records were quarantined (the rest committed): expected here, as the
# fixtures hold a repeated header and a truncated last line on purpose.
status=0
florarch ingest sensors fixtures/sensors/hcsr04/*.csv --kind ultrasonic --device social-garden-pi \
  --archive "$ARCHIVE" || status=$?
if [ "$status" -gt 1 ]; then exit "$status"; fi

echo "== archive log"
florarch log --archive "$ARCHIVE"
echo "== readings per sensor (flagged = quality flags set; see florarch schema sensor_readings)"
florarch query --archive "$ARCHIVE" \
  "SELECT sensor_id, count(*) AS readings, sum(CASE WHEN quality = 0 THEN 0 ELSE 1 END) AS flagged,
          round(avg(CASE WHEN quality = 0 THEN value END), 1) AS mean_valid_mm
   FROM sensor_readings GROUP BY sensor_id ORDER BY sensor_id"
echo "== quarantined records"
florarch query --archive "$ARCHIVE" "SELECT line, reason FROM quarantine ORDER BY source_path, line"
