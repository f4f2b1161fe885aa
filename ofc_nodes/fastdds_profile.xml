<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS (2.14) participant profile for ofc processes.

  Loaded through the FASTRTPS_DEFAULT_PROFILES_FILE environment variable, with
  ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT (see ofc_nodes/processes.py: ros_environment).
  Being the default participant profile, every rclpy context created by rmw_fastrtps_cpp
  starts from it.

  Discovery: with the defaults (5 initial announcements every 100 ms, then one every 3 s) a
  participant that comes up after its peer's initial burst is over can wait up to ~3 s
  before the two discover each other. Ten announcements 50 ms apart, then one every
  0.5 s, bound that wait to about half a second without measurable CPU cost.

  Transport: UDPv4 on the loopback interface only, no shared memory, and no multicast (the
  peers are found through the initial peer 127.0.0.1, as ROS_AUTOMATIC_DISCOVERY_RANGE=
  LOCALHOST does). Nothing leaves this host. Shared memory is left out because a writer
  that opens a reader's shared-memory port checks that port's listeners first, in the
  publishing thread, for up to healthy_check_timeout_ms (1000 ms by default): a killed or
  frozen reader held the plant's and the controller's publish calls for up to that long
  (issue #13.8; docs/reliability.md). ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST cannot be used
  with this profile: rmw_fastrtps_cpp (8.4) then adds its own shared-memory transport.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>ofc_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="ofc_fast_discovery" is_default_profile="true">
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
          <!-- A unicast locator so that no default multicast locator is made. -->
          <metatrafficUnicastLocatorList>
            <locator/>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </initialPeersList>
        </builtin>
        <userTransports>
          <transport_id>ofc_udp_loopback</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
