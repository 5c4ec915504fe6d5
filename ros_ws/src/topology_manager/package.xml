<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>topology_manager</name>
  <version>0.1.0</version>
  <description>rclpy node publishing the active (fixed or Markov-switching) communication graph for distributed output consensus experiments.</description>
  <maintainer email="dev@example.com">Consensus Framework Developers</maintainer>
  <license>Apache-2.0</license>

  <!-- setup.py -->
  <buildtool_depend>python3-setuptools</buildtool_depend>

  <!-- Every package topology_manager/ imports (tests/test_package_deps.py checks this). The node kit
       (parameters, spinning, QoS, readiness) and consensus_core come with consensus_agent, whose own
       package.xml declares numpy, scipy, sympy, yaml and matplotlib. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>consensus_interfaces</exec_depend>
  <exec_depend>consensus_agent</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
