<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hacoll_ros</name>
  <version>0.1.0</version>
  <description>Human-behaviour-aware motion planning for Universal Robots arms (Zhao and Pan):
    skeleton ingestion, human occupancy and cost maps, a STOMP planner and an OMPL RRT baseline.</description>
  <maintainer email="hacoll@example.com">hacoll_ros developers</maintainer>
  <license>Apache-2.0</license>

  <!-- Exactly what the code imports (test/packaging/test_package_xml.py walks the imports of
       hacoll_ros/ and launch/ and holds the module -> rosdep key table). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <!-- launch/hacoll.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- ROS packages of jazzy; the code imports their Python bindings (pinocchio, ompl), which
       requirements.txt installs from PyPI (pin, ompl). -->
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>ompl</exec_depend>
  <!-- pip only: these have no rosdep key (not in rosdep/python.yaml, no jazzy release), so none
       is declared here; install them with pip (requirements.txt):
         mcap (module mcap), rosbags (rosbags), edt (edt), lz4 and zstandard (installed with
         mcap; imported by the bag reader and reindexer), example-robot-data (UR URDFs read from
         its install prefix, not imported). Tests also need mcap-ros2-support (mcap_ros2).
       toppra (time-optimal timing, core/planning/timing.py) likewise: pip install 'toppra>=0.6,<0.7'.
       threadpoolctl (one BLAS thread per process, core/blas.py) likewise: no rosdep key was
       checked for it, so it is installed with pip (requirements.txt), not declared. -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
