<?xml version="1.0"?>
<!--
  The whole simulated loop: plant_simulator, observer, controller and reference, in real time.

  Real time (clock_mode realtime, the wall clock, no /clock) is what a robot sees: torques
  apply from the moment they arrive, and the plant's command watchdog is armed. The exact,
  step-by-step reproduction of the library's sampled run is lockstep; `ofc-loop` starts that
  (it also sets use_sim_time and the subscribers each node waits for, and records a bag).

    ros2 launch ofc simulation.launch.xml
    ros2 launch ofc simulation.launch.xml params_file:=$(ros2 pkg prefix ofc)/share/ofc/config/circle.yaml
-->
<launch>
  <arg name="params_file" default="$(find-pkg-share ofc)/config/paper_1.yaml"
       description="scenario: a ROS 2 parameter file of config/"/>
  <arg name="namespace" default="" description="namespace of the robot, e.g. robot1"/>

  <node pkg="ofc" exec="reference" name="reference" namespace="$(var namespace)"
        output="screen">
    <param from="$(var params_file)"/>
    <param name="clock_mode" value="realtime"/>
    <param name="use_sim_time" value="false"/>
  </node>

  <node pkg="ofc" exec="controller" name="controller" namespace="$(var namespace)"
        output="screen">
    <param from="$(var params_file)"/>
    <param name="clock_mode" value="realtime"/>
    <param name="use_sim_time" value="false"/>
  </node>

  <node pkg="ofc" exec="observer" name="observer" namespace="$(var namespace)"
        output="screen">
    <param from="$(var params_file)"/>
    <param name="clock_mode" value="realtime"/>
    <param name="use_sim_time" value="false"/>
  </node>

  <node pkg="ofc" exec="plant_simulator" name="plant_simulator" namespace="$(var namespace)"
        output="screen">
    <param from="$(var params_file)"/>
    <param name="clock_mode" value="realtime"/>
    <param name="use_sim_time" value="false"/>
  </node>
</launch>
