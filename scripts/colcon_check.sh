#!/usr/bin/env bash
# Stock ROS 2 build check: `colcon build` then `colcon test` + `colcon test-result` of ros_ws/src,
# the way a ROS user builds the workspace, with colcon-common-extensions from the venv
# (requirements.txt) and the venv's ROS 2 Jazzy wheels as the underlay.
#
# Build, install and log trees live in <venv>/colcon/{build,install,log} and are kept between runs
# (an unchanged workspace rebuilds in about 20 s instead of about 100 s from scratch). A stamp keyed
# on the sources, this script and the venv set-up skips the whole check when none of them changed
# since its last success (0.1 s). The install prefix is <venv>/colcon/install; tests read it from
# CONSENSUS_COLCON_INSTALL (set by scripts/test.sh).
#
# Usage: bash scripts/colcon_check.sh [--force]     (needs scripts/setup.sh to have run)
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
FORCE=0
for arg in "$@"; do
    case "$arg" in
        --force) FORCE=1 ;;
        -h|--help) sed -n '2,13p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "colcon_check.sh: unknown argument: $arg (try --help)" >&2; exit 2 ;;
    esac
done

# shellcheck disable=SC1091
source "$ROOT/scripts/env.sh"
VENV="$VIRTUAL_ENV"
BASE="$VENV/colcon"
say() { printf 'colcon: %s\n' "$*"; }
die() { printf 'colcon: ERROR: %s\n' "$*" >&2; exit 1; }

command -v colcon >/dev/null 2>&1 || die "colcon is not in the venv ($VENV); run: bash scripts/setup.sh"

# Inputs: every file under ros_ws/src (names and contents), this script, the venv's set-up stamp.
inputs_hash() {
    (
        cd "$ROOT"
        find ros_ws/src -type f ! -path '*/__pycache__/*' ! -name '*.pyc' ! -path '*.egg-info/*' -print0 \
            | LC_ALL=C sort -z | xargs -0 sha256sum
        sha256sum scripts/colcon_check.sh
        cat "$VENV/.stamps/all" 2>/dev/null || echo "no-setup-stamp"
    ) | sha256sum | cut -d' ' -f1
}
H="$(inputs_hash)"
STAMP="$VENV/.stamps/colcon"
if [[ "$FORCE" == 0 && -f "$STAMP" && "$(cat "$STAMP")" == "$H" && -f "$BASE/install/setup.sh" ]]; then
    say "up to date ($BASE/install)"
    exit 0
fi
rm -f "$STAMP"

# The venv prefix is the underlay (rosidl finds its typesupport packages through it).
case ":${AMENT_PREFIX_PATH:-}:" in
    *":$VENV:"*) ;;
    *) export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
esac
export PYTHONDONTWRITEBYTECODE=1
COMMON=(--base-paths "$ROOT/ros_ws/src" --build-base "$BASE/build" --install-base "$BASE/install")
LOG="$BASE/colcon-check.log"
mkdir -p "$BASE"
: >"$LOG"
run() {  # colcon with its output in $LOG; the tail of it on failure
    printf '\n=== colcon %s\n' "$*" >>"$LOG"
    if ! colcon --log-base "$BASE/log" "$@" --event-handlers console_direct+ >>"$LOG" 2>&1; then
        echo "---- last lines of $LOG ----" >&2
        tail -n 40 "$LOG" >&2
        die "colcon $1 failed (full log: $LOG)"
    fi
}

T0=$SECONDS
say "colcon build of ros_ws/src into $BASE/install (log: $LOG)"
run build "${COMMON[@]}" \
    --cmake-args -DPython3_EXECUTABLE="$VENV/bin/python" -DPython3_FIND_VIRTUALENV=ONLY -DBUILD_TESTING=ON
T1=$SECONDS
say "colcon test"
run test "${COMMON[@]}"
if ! out="$(colcon test-result --test-result-base "$BASE/build" --all 2>&1)"; then
    printf '%s\n' "$out" >&2
    die "colcon test-result reports failures"
fi
printf '%s\n' "$out" | tail -n 1 | sed 's/^/colcon: test-result: /'
printf '%s\n' "$H" >"$STAMP"
say "build $((T1 - T0)) s, test $((SECONDS - T1)) s; install prefix: $BASE/install"
