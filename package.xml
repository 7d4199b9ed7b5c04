<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>par4</name>
  <version>0.1.0</version>
  <description>
    ROS 2 software for a 4-DOF parallel robot cell: synchronous PD control with a time-delay
    estimator (SPD-TDE), PD and SPD baselines, IK service, trajectory generator, fault injector,
    simulated plant with closed-chain dynamics, recording, replay and reports.
  </description>
  <maintainer email="par4@example.com">par4 developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>par4_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <!-- par4_can (backend can, cell_emulator): python3-can is a rosdep key; cantools has none in
       rosdep (pip: cantools==45.1.0, requirements.txt), nor has msgpack for udp_multicast: python3-msgpack -->
  <exec_depend>python3-can</exec_depend>
  <exec_depend>python3-msgpack</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
