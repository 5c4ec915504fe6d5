#!/usr/bin/env bash
# Entry point of docker/Dockerfile: the ROS underlay and our workspace overlay sourced, then the
# command (default: the test suite), run from /opt/consensus.
set -e
# shellcheck disable=SC1090,SC1091
source "/opt/ros/${ROS_DISTRO:-jazzy}/setup.bash"
# shellcheck disable=SC1091
source /opt/consensus/ros_ws/install/setup.bash
cd /opt/consensus
exec "$@"
