#!/usr/bin/env bash
# Run the whole test suite in the project's virtual environment, bootstrapping
# it first (requirements-test.txt). Extra arguments go to pytest, e.g.
#   scripts/test.sh -k layout -x      (test/ is always collected; select with -k)
# test/conftest.py keeps DDS on loopback and picks a random ROS_DOMAIN_ID for
# the session. BLADE_OSC_TEST_TIMEOUT (s, default 600) bounds the whole run;
# a test stuck for 300 s gets its stack dumped (faulthandler).
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
VENV=${BLADE_OSC_VENV:-$ROOT/.venv}

bash "$ROOT/scripts/bootstrap.sh" --test
cd "$ROOT"

# Loopback DDS for anything started outside pytest too; conftest forces the same.
# shellcheck source=loopback-env.sh
source "$ROOT/scripts/loopback-env.sh"
export VIRTUAL_ENV=$VENV
export PATH="$VENV/bin:$PATH"
export PYTHONDONTWRITEBYTECODE=1

command=("$VENV/bin/python" -m pytest test -q -ra -p no:cacheprovider
         -o faulthandler_timeout=300 "$@")
limit=${BLADE_OSC_TEST_TIMEOUT:-600}
if command -v timeout >/dev/null 2>&1; then
    # In a terminal, --foreground keeps Ctrl-C working (only pytest itself is
    # timed out then); otherwise the whole process group is.
    foreground=()
    [[ -t 0 ]] && foreground=(--foreground)
    command=(timeout "${foreground[@]}" --kill-after=30 "$limit" "${command[@]}")
fi

status=0
"${command[@]}" || status=$?
case $status in
    0) ;;
    5) echo 'test.sh: pytest collected no tests: failing' >&2; status=1 ;;
    124|137) echo "test.sh: test run exceeded ${limit} s: stopped" >&2 ;;
esac
exit "$status"
