<?xml version="1.0"?>
<!--
  robot.launch.xml in one process: the reference, observer and controller of a robot that ofc
  did not write (docs/robot.md), with one executor (ofc-robot), the pick for a fast torque loop
  (BENCHMARKS.md). Each stays a node of its own, named reference, observer and controller,
  with its parameters and topics; the parameters and remappings below reach all three (the
  node has no name attribute: a name would rename all three).

    ros2 launch ofc robot_composed.launch.xml params_file:=/path/to/my_robot.yaml
    ros2 launch ofc robot_composed.launch.xml params_file:=/path/to/my_robot.yaml namespace:=robot1 \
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

  <node pkg="ofc" exec="ofc-robot" namespace="$(var namespace)" output="screen">
    <param from="$(var params_file)"/>
    <param name="clock_mode" value="realtime"/>
    <param name="use_sim_time" value="false"/>
    <param name="autostart" value="$(var autostart)"/>
    <remap from="pose" to="$(var pose_topic)"/>
    <remap from="effort_controller/commands" to="$(var effort_topic)"/>
  </node>
</launch>
