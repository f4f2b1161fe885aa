<?xml version="1.0"?>
<!--
  The observer, controller and reference for a robot that ofc did not write (docs/robot.md).

  The robot publishes its pose (geometry_msgs/PoseStamped in odom_frame) and takes the wheel
  torques as a ros2_control effort controller does (std_msgs/Float64MultiArray on
  effort_controller/commands, in the order of the `joints` parameter). Everything runs on the
  wall clock: clock_mode realtime, no /clock.

    ros2 launch ofc robot.launch.xml params_file:=/path/to/my_robot.yaml
    ros2 launch ofc robot.launch.xml params_file:=/path/to/my_robot.yaml namespace:=robot1 \
        pose_topic:=/mocap/robot1/pose
-->
<launch>
  <!-- No default: a real robot must not drive a simulation scenario (paper-1's path at
       1 m/s from the odom origin) because a file was left out. -->
  <arg name="params_file"
       description="ROS 2 parameter file of your robot (required): geometry and inertia, gains, reference"/>
  <arg name="namespace" default="" description="namespace of the robot, e.g. robot1"/>
  <arg name="pose_topic" default="pose" description="where the robot publishes its pose"/>
  <arg name="effort_topic" default="effort_controller/commands"
       description="where the robot's effort controller takes the wheel torques"/>
  <arg name="autostart" default="true"
       description="false: the nodes wait, unconfigured, for a lifecycle manager"/>

  <!-- The reference takes its t = 0 from the controller's tracking_start by default; it reads
       the pose with start_mode first_pose or recovery.enabled, hence the remap. -->
  <node pkg="ofc" exec="reference" name="reference" namespace="$(var namespace)"
        output="screen">
    <param from="$(var params_file)"/>
    <param name="clock_mode" value="realtime"/>
    <param name="use_sim_time" value="false"/>
    <param name="autostart" value="$(var autostart)"/>
    <remap from="pose" to="$(var pose_topic)"/>
  </node>

  <node pkg="ofc" exec="observer" name="observer" namespace="$(var namespace)"
        output="screen">
    <param from="$(var params_file)"/>
    <param name="clock_mode" value="realtime"/>
    <param name="use_sim_time" value="false"/>
    <param name="autostart" value="$(var autostart)"/>
    <remap from="pose" to="$(var pose_topic)"/>
  </node>

  <node pkg="ofc" exec="controller" name="controller" namespace="$(var namespace)"
        output="screen">
    <param from="$(var params_file)"/>
    <param name="clock_mode" value="realtime"/>
    <param name="use_sim_time" value="false"/>
    <param name="autostart" value="$(var autostart)"/>
    <remap from="pose" to="$(var pose_topic)"/>
    <remap from="effort_controller/commands" to="$(var effort_topic)"/>
  </node>
</launch>
