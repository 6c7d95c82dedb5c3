#!/usr/bin/env bash
# Create or update the project's virtual environment: .venv in the repo root.
#
#   scripts/bootstrap.sh          runtime set: requirements.txt
#   scripts/bootstrap.sh --test   test set:    requirements-test.txt
#
# Then the package itself, editable (`pip install -e .`): its console scripts
# (sim, monitor, rig) land in .venv/bin. Re-runs are quick: nothing is
# reinstalled while the requirements, setup.py/setup.cfg and this script are
# unchanged (a hash in .venv/.blade_osc-stamp-*). Quiet unless it installs
# something; errors always show. Python 3.11 is required (the ROS 2 Jazzy
# wheels on PyPI are cp311 only): $PYTHON, else python3.11, else python3.
# BLADE_OSC_VENV overrides the location of the environment.
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
VENV=${BLADE_OSC_VENV:-$ROOT/.venv}
MODE=runtime

log() { printf 'bootstrap: %s\n' "$*" >&2; }
die() { log "error: $*"; exit 1; }

case ${1:-} in
    '') ;;
    --test) MODE=test ;;
    -h|--help) sed -n '2,13p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) die "unknown argument '$1' (usage: scripts/bootstrap.sh [--test])" ;;
esac
[[ $# -le 1 ]] || die 'too many arguments (usage: scripts/bootstrap.sh [--test])'

# One bootstrap at a time per checkout (rig.sh and test.sh may start together).
if command -v flock >/dev/null 2>&1; then
    LOCK="${TMPDIR:-/tmp}/blade_osc-bootstrap-$(printf '%s' "$VENV" | sha256sum | cut -c1-16).lock"
    exec 9>"$LOCK"
    flock 9
fi

is_py311() { "$1" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' >/dev/null 2>&1; }

pick_python() {
    if [[ -n ${PYTHON:-} ]]; then
        is_py311 "$PYTHON" || die "PYTHON=$PYTHON is not a working Python 3.11"
        printf '%s\n' "$PYTHON"
        return
    fi
    local candidate
    for candidate in python3.11 python3; do
        if command -v "$candidate" >/dev/null 2>&1 && is_py311 "$candidate"; then
            printf '%s\n' "$candidate"
            return
        fi
    done
    die 'Python 3.11 not found (the ROS 2 Jazzy wheels are cp311 only); set PYTHON=/path/to/python3.11'
}

venv_ok() { [[ -x $VENV/bin/python ]] && is_py311 "$VENV/bin/python"; }

make_venv() {
    local python=$1 errors
    errors=$(mktemp)
    rm -rf "$VENV"
    # Debian's venv says what is missing on stdout, not stderr: keep both.
    if "$python" -m venv "$VENV" >"$errors" 2>&1; then
        rm -f "$errors"
        return 0
    fi
    rm -rf "$VENV"
    # As root, or through sudo where it needs no password (no prompt in CI).
    local as_root=()
    if [[ $(id -u) -ne 0 ]] && command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
        as_root=(sudo -n)
    fi
    if grep -q ensurepip "$errors" && [[ $(id -u) -eq 0 || ${#as_root[@]} -gt 0 ]] \
            && command -v apt-get >/dev/null 2>&1; then
        log "$python -m venv failed for lack of ensurepip: apt-get install python3.11-venv"
        "${as_root[@]}" env DEBIAN_FRONTEND=noninteractive apt-get update -qq >/dev/null \
            || die 'apt-get update failed'
        "${as_root[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3.11-venv \
            >/dev/null || die "apt-get install python3.11-venv failed"
        if ! "$python" -m venv "$VENV" >"$errors" 2>&1; then
            cat "$errors" >&2
            rm -rf "$VENV" "$errors"
            die "$python -m venv failed after installing python3.11-venv"
        fi
        rm -f "$errors"
        return 0
    fi
    cat "$errors" >&2
    if grep -q ensurepip "$errors"; then
        rm -f "$errors"
        die "$python -m venv failed: no ensurepip; install python3.11-venv (Debian/Ubuntu, as root: apt-get install python3.11-venv) and re-run"
    fi
    rm -f "$errors"
    die "$python -m venv $VENV failed"
}

# pip, quiet; the machine's pip.conf points at extra local indexes that may
# not exist, whose "is ignored" warnings are noise. Other output stays visible.
pip_install() {
    local status
    set +e
    PIP_NO_INPUT=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
        "$VENV/bin/python" -m pip install --quiet "$@" 2>&1 \
        | grep -v -e 'is ignored: it is neither a file nor a directory' >&2
    status=${PIPESTATUS[0]}
    set -e
    return "$status"
}

fingerprint() {  # fingerprint MODE FILE...: what an install of MODE depends on
    local mode=$1
    shift
    {
        printf '%s\n%s\n%s\n' "$mode" "$ROOT" "$VENV"
        "$VENV/bin/python" -VV
        cat "${BASH_SOURCE[0]}" "$@"
    } | sha256sum | cut -d' ' -f1
}

stamp_matches() { [[ -f $VENV/.blade_osc-stamp-$1 && $(cat "$VENV/.blade_osc-stamp-$1") == "$2" ]]; }

# Sourced (test_bootstrap.py), only the functions above are defined.
[[ ${BASH_SOURCE[0]} == "$0" ]] || return 0

if ! venv_ok; then
    PY=$(pick_python)
    log "creating $VENV with $("$PY" -V 2>&1)"
    make_venv "$PY"
fi

SETUP_FILES=("$ROOT/setup.py" "$ROOT/setup.cfg")
WANT_TEST=$(fingerprint test "$ROOT/requirements.txt" "$ROOT/requirements-test.txt" "${SETUP_FILES[@]}")
if [[ $MODE == test ]]; then
    REQUIREMENTS=$ROOT/requirements-test.txt
    WANT=$WANT_TEST
    stamp_matches test "$WANT" && exit 0
else
    REQUIREMENTS=$ROOT/requirements.txt
    WANT=$(fingerprint runtime "$ROOT/requirements.txt" "${SETUP_FILES[@]}")
    # The test set includes the runtime set.
    stamp_matches runtime "$WANT" && exit 0
    stamp_matches test "$WANT_TEST" && exit 0
fi

start=$SECONDS
log "installing $(basename "$REQUIREMENTS") and blade_osc (editable) into $VENV"
rm -f "$VENV/.blade_osc-stamp-$MODE"
"$VENV/bin/python" -m pip --version >/dev/null 2>&1 || die "$VENV has no pip; remove $VENV and re-run"
pip_install -r "$REQUIREMENTS" || die "pip install -r $REQUIREMENTS failed"
# PEP 660 editable install, in pip's isolated build environment: the venv's
# own setuptools (65) lacks bdist_wheel without the wheel package, so
# --no-build-isolation fails. Console scripts go to $VENV/bin (setup.cfg's
# install_scripts=$base/lib/blade_osc only applies to colcon/setup.py builds).
pip_install --no-deps -e "$ROOT" || die "pip install -e $ROOT failed"
printf '%s\n' "$WANT" >"$VENV/.blade_osc-stamp-$MODE"
log "ready in $((SECONDS - start)) s"
