<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ofc</name>
  <version>0.1.0</version>
  <description>
    Output-feedback tracking controller of Do, Jiang and Pan (2004) for a differential-drive
    mobile robot: algorithm library, simulation and ROS 2 nodes.
  </description>

  <maintainer email="ofc@example.com">ofc maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-sympy</exec_depend>
  <!-- Compiles the plant's and the predictor's flat loops (ofc_robot/compiled.py); without
       it they run as Python, slower. -->
  <exec_depend>python3-numba</exec_depend>
  <!-- ofc-loop writes its bags with the rosbags library (pip). -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- ofc-study runs its chunks on a Dask cluster with dask[distributed] (pip). -->
  <exec_depend>python3-dask-distributed-pip</exec_depend>
  <!-- For the files in launch/ (ros2 launch ofc robot.launch.xml). -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>launch_xml</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-pytest-xdist</test_depend>
  <!-- test_packaging.py reads setup.py's arguments through setuptools. -->
  <test_depend>python3-setuptools</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
