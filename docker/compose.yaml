# The paper's example (configs/paper_fixed.yaml) with one container per ROS node: five agents, the
# topology manager and the recorder, on one compose network; DDS discovery between the containers
# is Fast DDS's default (multicast on that network). The bag is written to ./bags/run1 next to this
# file (a bind mount; it must not exist yet). From the repository root:
#
#   docker compose -f docker/compose.yaml -p consensus up --build
#   # ... wait for the topology manager's "run complete" line, then (the recorder closes the bag):
#   docker compose -f docker/compose.yaml -p consensus down
#
# See docker/README.md.

x-node: &node
  # One image for all services; every service names the same build (cached after the first).
  image: consensus:jazzy
  build:
    context: ..
    dockerfile: docker/Dockerfile
  environment:
    ROS_DOMAIN_ID: "${ROS_DOMAIN_ID:-0}"
  networks: [dds]
  init: true
  # rclpy turns SIGTERM into a clean shutdown; the recorder then closes the bag (metadata.yaml).
  stop_signal: SIGTERM
  stop_grace_period: 30s

services:
  recorder:
    <<: *node
    command: >-
      python3 -m consensus_agent.recorder_node --ros-args
      -p config:=/opt/consensus/configs/paper_fixed.yaml -p output:=/bags/run1
    volumes:
      - ./bags:/bags

  topology_manager:
    <<: *node
    command: >-
      python3 -m topology_manager.topology_node --ros-args
      -p config:=/opt/consensus/configs/paper_fixed.yaml -p expect_recorder:=true
    depends_on: [recorder]

  agent1:
    <<: *node
    command: >-
      python3 -m consensus_agent.agent_node --ros-args
      -p config:=/opt/consensus/configs/paper_fixed.yaml -p agent:=agent1 -r __node:=agent1
    depends_on: [topology_manager]

  agent2:
    <<: *node
    command: >-
      python3 -m consensus_agent.agent_node --ros-args
      -p config:=/opt/consensus/configs/paper_fixed.yaml -p agent:=agent2 -r __node:=agent2
    depends_on: [topology_manager]

  agent3:
    <<: *node
    command: >-
      python3 -m consensus_agent.agent_node --ros-args
      -p config:=/opt/consensus/configs/paper_fixed.yaml -p agent:=agent3 -r __node:=agent3
    depends_on: [topology_manager]

  agent4:
    <<: *node
    command: >-
      python3 -m consensus_agent.agent_node --ros-args
      -p config:=/opt/consensus/configs/paper_fixed.yaml -p agent:=agent4 -r __node:=agent4
    depends_on: [topology_manager]

  agent5:
    <<: *node
    command: >-
      python3 -m consensus_agent.agent_node --ros-args
      -p config:=/opt/consensus/configs/paper_fixed.yaml -p agent:=agent5 -r __node:=agent5
    depends_on: [topology_manager]

networks:
  dds:
    driver: bridge
