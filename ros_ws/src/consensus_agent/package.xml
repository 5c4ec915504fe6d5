<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>consensus_agent</name>
  <version>0.1.0</version>
  <description>rclpy agent and recorder nodes for distributed output consensus of nonlinear multi-agent systems, and the ROS-free design library consensus_core.</description>
  <maintainer email="dev@example.com">Consensus Framework Developers</maintainer>
  <license>Apache-2.0</license>

  <!-- setup.py -->
  <buildtool_depend>python3-setuptools</buildtool_depend>

  <!-- Every package a module of consensus_agent/ or consensus_core/ imports (tests/test_package_deps.py
       checks this against the imports). consensus_agent never imports topology_manager: the
       in-process runner finds its node class through the entry-point group consensus_agent.nodes
       (consensus_agent/registry.py), so the dependency points one way only. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>consensus_interfaces</exec_depend>
  <exec_depend>domain_coordinator</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-sympy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- No rosdep keys: rosbags (bag reader/writer of the recorder and the analysis), mcap (salvage of killed
       recordings, consensus_core.bag.recover) and backports.zstd (MCAP chunk decompression, Python < 3.14)
       are not packaged for Ubuntu/ROS. Install them with pip: requirements.txt, or see docker/Dockerfile. -->

  <!-- The test suite (tests/ at the repository root). mcap-ros2-support (tests/test_bag_compat.py)
       has no rosdep key either: pip. -->
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
