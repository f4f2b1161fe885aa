<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS (2.14) participant profile for ofc processes that talk across hosts
  (ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET, or OFF or SYSTEM_DEFAULT chosen by the user): UDPv4 on
  every interface, no shared memory, with the discovery timing of fastdds_profile.xml (which
  says why both). ofc_nodes/tools/processes.py: ros_environment loads it for any range but
  LOCALHOST.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>ofc_udp</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="ofc_network" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>10</count>
              <period>
                <sec>0</sec>
                <nanosec>50000000</nanosec>
              </period>
            </initialAnnouncements>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>500000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
        <userTransports>
          <transport_id>ofc_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
