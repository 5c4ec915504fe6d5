# syntax=docker/dockerfile:1
#
# Stock ROS 2 Jazzy (official ros:jazzy image: Ubuntu 24.04, Python 3.12, ROS from apt, rosdep and
# colcon included): dependencies with rosdep from our package.xml files, the few without a rosdep
# key with pip, then `colcon build` of ros_ws. Build from the repository root:
#
#   docker build -f docker/Dockerfile -t consensus:jazzy .
#
# The image runs any command in the sourced workspace (docker/entrypoint.sh); by default the test
# suite. docker/compose.yaml runs the paper's example with one container per node. See docker/README.md.
FROM ros:jazzy

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ENV DEBIAN_FRONTEND=noninteractive
WORKDIR /opt/consensus

# 1. System and ROS dependencies from the manifests alone (this layer is rebuilt only when a
#    package.xml changes). rosdep resolves python3-numpy, python3-scipy, ... to Ubuntu packages.
COPY ros_ws/src/consensus_interfaces/package.xml ros_ws/src/consensus_interfaces/package.xml
COPY ros_ws/src/consensus_agent/package.xml ros_ws/src/consensus_agent/package.xml
COPY ros_ws/src/topology_manager/package.xml ros_ws/src/topology_manager/package.xml
# hadolint ignore=DL3008
RUN apt-get update \
 && rosdep update --rosdistro "$ROS_DISTRO" \
 && rosdep install --from-paths ros_ws/src --ignore-src --rosdistro "$ROS_DISTRO" -y \
 && apt-get install -y --no-install-recommends python3-pip \
 && rm -rf /var/lib/apt/lists/*

# 2. No rosdep key (see the comments in ros_ws/src/consensus_agent/package.xml): pip, into the system
#    interpreter (PEP 668 opt-out), at the versions constraints.txt pins. numpy is already there from
#    apt (python3-numpy), so pip leaves it alone.
RUN python3 -m pip install --no-cache-dir --break-system-packages \
        rosbags==0.11.9 mcap==1.6.0 mcap-ros2-support==0.6.0

# 3. The workspace: colcon build (consensus_interfaces, consensus_agent, topology_manager).
COPY . /opt/consensus
WORKDIR /opt/consensus/ros_ws
RUN rm -rf ../.venv build install log \
 && . "/opt/ros/$ROS_DISTRO/setup.bash" \
 && colcon build --event-handlers console_direct+ \
 && rm -rf build log \
 && . install/setup.bash \
 && python3 -c 'from consensus_interfaces.msg import AgentState, Topology, Experiment; import consensus_core, consensus_agent, topology_manager' \
 && chmod +x /opt/consensus/docker/entrypoint.sh
WORKDIR /opt/consensus

# DDS discovery is left at Jazzy's defaults (ROS_AUTOMATIC_DISCOVERY_RANGE unset = SUBNET, multicast):
# containers on one compose network find each other. Only UDP transport: Fast DDS shared memory does
# not cross containers, and a killed node leaves no segments behind. Override with -e / environment:.
ENV FASTDDS_BUILTIN_TRANSPORTS=UDPv4 \
    MPLBACKEND=Agg \
    PYTHONUNBUFFERED=1

ENTRYPOINT ["/opt/consensus/docker/entrypoint.sh"]
CMD ["python3", "-m", "pytest", "-m", "not slow"]
