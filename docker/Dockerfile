# syntax=docker/dockerfile:1
#
# Stock ROS 2 Jazzy (Ubuntu 24.04, Python 3.12, ROS from apt): build the workspace with
# colcon and, by default, run the test suite. Build from the repository root:
#
#   docker build -f docker/Dockerfile -t consensus:jazzy .
#   docker run --rm consensus:jazzy                      # whole test suite
#   docker run --rm consensus:jazzy -m "not slow" -x     # extra arguments go to pytest
#   docker run --rm -it --entrypoint bash consensus:jazzy
#
# See docker/README.md (what was and was not verified).
FROM ros:jazzy

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ENV DEBIAN_FRONTEND=noninteractive

# Python dependencies from Ubuntu (the rosdep keys named in our package.xml files) and the
# ROS packages we build against (already in ros:jazzy; listed so the intent is explicit).
RUN apt-get update \
 && apt-get install -y --no-install-recommends \
        python3-numpy python3-scipy python3-sympy python3-yaml python3-matplotlib \
        python3-pytest python3-pytest-timeout python3-pip \
        ros-jazzy-rclpy ros-jazzy-std-msgs ros-jazzy-ament-index-python \
        ros-jazzy-rosidl-default-generators ros-jazzy-rosidl-default-runtime \
 && rm -rf /var/lib/apt/lists/*

# rosbags has no Ubuntu/rosdep package: pip, into the system interpreter (PEP 668 opt-out).
# numpy is already satisfied by python3-numpy, so pip leaves the apt numpy alone.
RUN python3 -m pip install --no-cache-dir --break-system-packages 'rosbags>=0.11,<0.12'

WORKDIR /opt/consensus
COPY . /opt/consensus

# Build the three packages (consensus_interfaces, consensus_agent, topology_manager).
RUN rm -rf .venv ros_ws/build ros_ws/install ros_ws/log \
 && source /opt/ros/jazzy/setup.bash \
 && cd ros_ws \
 && colcon build --event-handlers console_direct+ \
 && rm -rf build log \
 && source install/setup.bash \
 && python3 -c 'from consensus_interfaces.msg import AgentState, Topology, Experiment; import consensus_core, consensus_agent, topology_manager'

# Same isolation defaults as scripts/test.sh; override with docker run -e ...
ENV ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
    FASTDDS_BUILTIN_TRANSPORTS=UDPv4 \
    MPLBACKEND=Agg

# Interactive shells get the ROS underlay (from the image's entrypoint/.bashrc) and our overlay.
RUN echo 'source /opt/ros/jazzy/setup.bash && source /opt/consensus/ros_ws/install/setup.bash' >> /root/.bashrc

# ros:jazzy's /ros_entrypoint.sh sources /opt/ros/jazzy/setup.bash and then execs the command.
ENTRYPOINT ["/ros_entrypoint.sh", "bash", "-c", "source /opt/consensus/ros_ws/install/setup.bash && exec python3 -m pytest \"$@\"", "pytest"]
CMD []
