#!/usr/bin/env bash
# Run the rig (python -m blade_osc.rig) in the project's virtual environment,
# bootstrapping it first. Arguments go to blade_osc.rig.
#
# DDS stays on loopback: the package's Fast DDS profile, discovery range
# SYSTEM_DEFAULT (LOCALHOST would make rmw_fastrtps open 0.0.0.0 next to the
# profile's transports), and a random ROS_DOMAIN_ID in 1..100 unless
# ROS_DOMAIN_ID is set.
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
VENV=${BLADE_OSC_VENV:-$ROOT/.venv}

bash "$ROOT/scripts/bootstrap.sh"

# shellcheck source=loopback-env.sh
source "$ROOT/scripts/loopback-env.sh"
if [[ -z ${ROS_DOMAIN_ID:-} ]]; then
    ROS_DOMAIN_ID=$((RANDOM % 100 + 1))
    printf 'rig: ROS_DOMAIN_ID=%s (loopback only)\n' "$ROS_DOMAIN_ID" >&2
fi
export ROS_DOMAIN_ID

export VIRTUAL_ENV=$VENV
export PATH="$VENV/bin:$PATH"
exec "$VENV/bin/python" -m blade_osc.rig "$@"
