#!/usr/bin/env bash
# venv.sh REQUIREMENTS - create (or reuse) the Python venv of a requirements file of this folder
# and print its python's path as the last line.
#
# The venv is ${FLORARCH_VENV_DIR:-$HOME/.cache/florarch/venvs}/<file's name>. An existing venv is
# reused without pip when its recorded copy of the requirements is unchanged and the modules of
# the file's "# imports:" line import. A failure (no network, a wheel missing) exits non-zero
# naming the requirements file: the tests then fail, they never skip.
set -euo pipefail
reqs=$(cd "$(dirname "$1")" && pwd)/$(basename "$1")
name=$(basename "$reqs" .txt)
venv="${FLORARCH_VENV_DIR:-$HOME/.cache/florarch/venvs}/$name"
py="$venv/bin/python"
stamp="$venv/florarch-requirements.txt"
imports=$(sed -n 's/^# imports: //p' "$reqs" | tr ' ' ',')
check="import $imports"
if [ -x "$py" ] && cmp -s "$reqs" "$stamp" && "$py" -c "$check" 2>/dev/null; then
  echo "venv.sh: reusing $venv ($name unchanged)" >&2
else
  mkdir -p "$(dirname "$venv")"
  [ -x "$py" ] || python3 -m venv "$venv" >&2
  if ! "$py" -m pip install -q --disable-pip-version-check -r "$reqs" >&2; then
    echo "venv.sh: pip could not install $reqs into $venv" >&2
    exit 1
  fi
  "$py" -c "$check"
  cp "$reqs" "$stamp"
  echo "venv.sh: installed $reqs into $venv" >&2
fi
echo "$py"
