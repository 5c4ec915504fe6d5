# Source me (bash or zsh):  source scripts/env.sh
# Activates the project venv made by scripts/setup.sh and sets what ROS needs at run time.
# Nothing here builds anything; run scripts/setup.sh (or scripts/test.sh) first.

if [ -n "${BASH_VERSION:-}" ]; then
    _consensus_here="${BASH_SOURCE[0]}"
elif [ -n "${ZSH_VERSION:-}" ]; then
    _consensus_here="${(%):-%x}"
else
    _consensus_here="$0"
fi
CONSENSUS_ROOT="$(cd "$(dirname "$_consensus_here")/.." && pwd)"
unset _consensus_here
_consensus_venv="${CONSENSUS_VENV:-$CONSENSUS_ROOT/.venv}"

if [ ! -f "$_consensus_venv/bin/activate" ]; then
    echo "env.sh: no venv at $_consensus_venv; run: bash $CONSENSUS_ROOT/scripts/setup.sh" >&2
    unset _consensus_venv
    return 1 2>/dev/null || exit 1
fi

export CONSENSUS_ROOT
# shellcheck disable=SC1091
. "$_consensus_venv/bin/activate"

# ament_index lookups (e.g. the share dir of consensus_interfaces) search AMENT_PREFIX_PATH.
# Our packages are installed into the venv prefix. (The venv also sets this for its own
# interpreters through a .pth file; exporting it helps non-Python tools too.)
case ":${AMENT_PREFIX_PATH:-}:" in
    *":$_consensus_venv:"*) ;;
    *) export AMENT_PREFIX_PATH="$_consensus_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
esac
# Headless plotting unless the user chose a backend.
export MPLBACKEND="${MPLBACKEND:-Agg}"
unset _consensus_venv
