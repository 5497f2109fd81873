#!/usr/bin/env bash
# setup-scaleout.sh - create (or reuse) the Python venv the scale-out tests run their engines in:
# Dask distributed and Spark (pyspark on the machine's Java 17), reading an archive version
# through `florarch manifest`, and moto's S3 server (with boto3) that the object-storage tests
# start on 127.0.0.1. Kept apart from the peers' venv: pyspark alone is ~400 MB.
#
# Usage:  bash tests/tools/setup-scaleout.sh   # venv at ${SCALEOUT_VENV:-$HOME/.cache/florarch-scaleout}
# Idempotent: an unchanged requirement list with working imports runs no pip. Prints the
# venv's python path as the last line.
set -euo pipefail
VENV="${SCALEOUT_VENV:-$HOME/.cache/florarch-scaleout}"
REQS=(
  pyspark==4.3.0
  dask==2026.8.0
  distributed==2026.8.0
  pandas==3.1.1
  pyarrow==26.0.1
  "moto[server]==5.2.7"
)
PY="$VENV/bin/python"
STAMP="$VENV/florarch-scaleout-requirements.txt"
want="$(printf '%s\n' "${REQS[@]}")"
check='import pyspark, dask.dataframe, distributed, pandas, pyarrow, moto.server, boto3'
if [ -x "$PY" ] && [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ] && "$PY" -c "$check" 2>/dev/null; then
  echo "reusing $VENV (requirements unchanged)" >&2
else
  [ -x "$PY" ] || python3 -m venv "$VENV"
  "$PY" -m pip install -q --disable-pip-version-check "${REQS[@]}" >&2
  "$PY" -c "$check"
  printf '%s\n' "$want" > "$STAMP"
  echo "installed into $VENV" >&2
fi
# Spark needs a Java 17 or newer on PATH (Debian's openjdk-17-jre-headless).
if ! command -v java >/dev/null; then
  echo "setup-scaleout: no java on PATH (apt-get install openjdk-17-jre-headless)" >&2
  exit 1
fi
echo "$PY"
