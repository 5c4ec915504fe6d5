#!/usr/bin/env bash
# Run the test suite: scripts/setup.sh (fast when nothing changed), then pytest over tests/
# with the venv python. Extra arguments go to pytest (paths relative to the repo root), e.g.
#   bash scripts/test.sh -m "not slow" -x
#   bash scripts/test.sh tests/test_interfaces.py -k rosbags
#
# Per-run isolation defaults for ROS tests (each kept if already set):
#   ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST  no discovery traffic beyond this machine
#   FASTDDS_BUILTIN_TRANSPORTS=UDPv4         no Fast DDS shared-memory segments left behind by killed processes
#   ROS_DOMAIN_ID=<random 1..100>            concurrent runs on one machine do not see each other
#   ROS_LOG_DIR=<repo>/log/ros               rclpy log files stay out of ~/.ros
# With CI set, the whole pytest run is also bounded (CONSENSUS_TEST_TIMEOUT, default 2400 s).
#
# Stock ROS build check: scripts/colcon_check.sh (colcon build + colcon test of ros_ws; about 20 s
# with its kept build trees, 0.1 s when nothing changed) runs before pytest for the whole suite (no
# arguments) and under CI; CONSENSUS_COLCON=1 forces it for a partial run, CONSENSUS_COLCON=0 skips it.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

bash "$ROOT/scripts/setup.sh"
# shellcheck disable=SC1091
source "$ROOT/scripts/env.sh"

export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export FASTDDS_BUILTIN_TRANSPORTS="${FASTDDS_BUILTIN_TRANSPORTS:-UDPv4}"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$((1 + RANDOM % 100))}"
export ROS_LOG_DIR="${ROS_LOG_DIR:-$ROOT/log/ros}"
export MPLBACKEND="${MPLBACKEND:-Agg}"
export PYTHONFAULTHANDLER=1

if [[ "${CONSENSUS_COLCON:-}" == 1 || ( "${CONSENSUS_COLCON:-}" != 0 && ( $# -eq 0 || -n "${CI:-}" ) ) ]]; then
    bash "$ROOT/scripts/colcon_check.sh"
    # tests/test_installed_layout.py checks this install instead of building its own.
    export CONSENSUS_COLCON_INSTALL="$VIRTUAL_ENV/colcon/install"
fi

echo "test: ROS_DOMAIN_ID=$ROS_DOMAIN_ID ROS_AUTOMATIC_DISCOVERY_RANGE=$ROS_AUTOMATIC_DISCOVERY_RANGE FASTDDS_BUILTIN_TRANSPORTS=$FASTDDS_BUILTIN_TRANSPORTS"

cd "$ROOT"
cmd=(python -m pytest "$@")
if [[ $# -eq 0 ]]; then
    cmd+=(--durations=25)     # the whole suite: list the slowest tests (CI time budget, docs/testing.md)
fi
if [[ -n "${CI:-}" ]] && command -v timeout >/dev/null 2>&1; then
    # Hard bound for unattended runs (a test hung inside a C call defeats pytest-timeout).
    cmd=(timeout --kill-after=30 "${CONSENSUS_TEST_TIMEOUT:-2400}" "${cmd[@]}")
fi

set +e
"${cmd[@]}"
rc=$?
set -e

case "$rc" in
    0) ;;
    5) echo "test: ERROR: pytest collected no tests (exit 5); treating that as a failure" >&2 ;;
    124) echo "test: ERROR: the test run exceeded ${CONSENSUS_TEST_TIMEOUT:-2400} s and was stopped" >&2 ;;
    *) echo "test: pytest failed (exit $rc)" >&2 ;;
esac
exit "$rc"
