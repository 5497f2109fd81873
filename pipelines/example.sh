#!/usr/bin/env bash
# The main job over the project's own fixtures: `florarch run pipelines/example.toml` (which
# creates ./archive on first use and ingests what is new: sensor logs, the bonsai site's scan
# timesteps, a marker load test with its force log, a plant stem sequence, a growth-event log), then the summary
# of the archive version it leaves. Running it again ingests nothing.
set -euo pipefail
cd "$(dirname "$0")/.."
florarch() { cargo run --quiet --bin florarch -- "$@"; }

# Exit 1 means some records were quarantined (the rest committed): expected here, as the
# sensor fixtures hold a repeated header and a truncated last line on purpose.
status=0
florarch run pipelines/example.toml || status=$?
if [ "$status" -gt 1 ]; then exit "$status"; fi

echo
florarch summary
