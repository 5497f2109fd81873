#!/usr/bin/env bash
# The tests, with everything they need set up first:
#
#   bash tests/run.sh            # the default tier: every test, one case of each heavy kind
#   bash tests/run.sh --stress   # the stress tier: the heavy tests' full cases (8 x 50 writers,
#                                # every kill point, 20 random kills, a 300 s fuzz) and the
#                                # bucket tests on Garage
#
# Installs what is missing (Debian's fonts-dejavu-core for the charts, time for peak memory,
# libusb for Open3D, Java 17 for Spark, Chromium for the report's test, mdBook for the book's test, Garage for the stress
# tier), makes the
# Python venvs of tests/tools/requirements-*.txt, builds the binary a lab runs (no test
# hooks) beside the tests' one, and runs cargo test. A
# prerequisite that cannot be installed stops it with an error naming it: nothing is skipped.
# Extra arguments go to cargo test (say, a test's name).
set -euo pipefail
cd "$(dirname "$0")/.."
tier=default
if [ "${1:-}" = "--stress" ]; then
  tier=stress
  shift
fi
started=$(date +%s)
fail() {
  echo "tests/run.sh: $1" >&2
  exit 1
}
apt_install() { # PACKAGE: Debian's package, installed as root
  command -v apt-get >/dev/null || fail "$1 is missing and this machine has no apt-get: install it"
  [ "$(id -u)" = 0 ] || fail "$1 is missing: install it (apt-get install $1, as root)"
  apt-get install -y "$1" >/dev/null 2>&1 ||
    { apt-get update >/dev/null 2>&1 && apt-get install -y "$1" >/dev/null 2>&1; } ||
    fail "apt-get install $1 failed"
}
[ -f /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf ] || apt_install fonts-dejavu-core
[ -x /usr/bin/time ] || apt_install time
# Open3D (ICP's peer) loads libusb when imported.
ls /usr/lib/*/libusb-1.0.so.0 >/dev/null 2>&1 || apt_install libusb-1.0-0
command -v java >/dev/null || apt_install openjdk-17-jre-headless
# Chromium, headless, opens the morning report as a reader would (tests/e2e/report.rs).
command -v chromium >/dev/null || apt_install chromium
java_major=$(java -version 2>&1 | sed -n 's/.*version "\([0-9]*\).*/\1/p' | head -n 1)
[ "${java_major:-0}" -ge 17 ] || fail "Spark needs Java 17 or newer; java is ${java_major:-unknown}"
command -v python3 >/dev/null || fail "python3 is missing (the peers' venvs are made with it)"
# mdBook at the version the book is written for, built once into a cache outside the clone.
tools="${FLORARCH_TOOLS_DIR:-$HOME/.cache/florarch/tools}"
if ! "$tools/bin/mdbook" --version 2>/dev/null | grep -q "v0.5.4"; then
  echo "tests/run.sh: building mdBook 0.5.4 into $tools (once)" >&2
  cargo install mdbook --version 0.5.4 --locked --no-default-features --features search \
    --root "$tools" >/dev/null 2>&1 || fail "cargo install mdbook 0.5.4 failed"
fi
export FLORARCH_MDBOOK="$tools/bin/mdbook"
# Garage, the real S3 server of the stress tier's bucket tests (tests/e2e/garage.rs), built
# once the same way: unoptimised (on this 2-core machine 512 s with the stress tier running
# beside it, against 750 s alone for a release build; its tests take about as long) and with
# only what a one-node sqlite server needs.
garage="$tools/garage-2.5.0-debug/bin/garage"
if [ "$tier" = stress ] || [[ " $* " == *garage* ]]; then
  if ! "$garage" --version 2>/dev/null | grep -q "cargo:2.5.0"; then
    echo "tests/run.sh: building Garage 2.5.0 into $tools/garage-2.5.0-debug (once)" >&2
    cargo install garage --version 2.5.0 --locked --debug --no-default-features \
      --features bundled-libs,sqlite --root "$tools/garage-2.5.0-debug" >/dev/null 2>&1 ||
      fail "cargo install garage 2.5.0 failed"
  fi
  export FLORARCH_GARAGE="$garage"
fi
FLORARCH_PEERS_PYTHON=$(bash tests/tools/venv.sh tests/tools/requirements-peers.txt | tail -n 1) ||
  fail "the peers' venv (tests/tools/requirements-peers.txt) could not be made"
FLORARCH_SCALEOUT_PYTHON=$(bash tests/tools/venv.sh tests/tools/requirements-scaleout.txt | tail -n 1) ||
  fail "the scale-out venv (tests/tools/requirements-scaleout.txt) could not be made"
export FLORARCH_PEERS_PYTHON FLORARCH_SCALEOUT_PYTHON
# The binary a lab runs (without the test hooks), for the test that checks it ignores them.
cargo build --locked --bin florarch
target=$(cargo metadata --format-version 1 --no-deps --locked |
  python3 -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')
# A copy: the tests' build (with the hooks) is uplifted to the same debug/florarch.
cp "$target/debug/florarch" "$target/florarch-plain"
export FLORARCH_PLAIN_BIN="$target/florarch-plain"
if [ "$tier" = default ]; then
  # Garage's tests are the stress tier's (unless named).
  [ $# -gt 0 ] || set -- -- --skip garage::
  cargo test --locked --features test-hooks "$@"
else
  FLORARCH_STRESS=1 cargo test --locked --features test-hooks --test e2e --test fuzz "$@" -- \
    crash_matrix:: crash::sigkill_at_random concurrency::writers_without_the_file_lock \
    s3::writers_on_many_machines every_reader_survives_damaged_input garage::
fi
echo "tests/run.sh: the $tier tier passed in $(($(date +%s) - started)) s (setup and build included)"
