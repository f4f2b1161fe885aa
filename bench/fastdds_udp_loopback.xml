<?xml version="1.0" encoding="UTF-8"?>
<!--
  A Fast DDS (2.14) participant profile for bench/kill_stall.py --udp-loopback: UDPv4 on the
  loopback interface only, no shared memory, no multicast (the initial peer 127.0.0.1), with
  the discovery timing of ofc_nodes/fastdds_profile.xml. Used with
  ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT: with LOCALHOST, rmw_fastrtps_cpp (8.4) adds its
  own shared-memory transport whatever the profile says.

  Not shipped: with it, test_bad_values_are_rejected_counted_and_never_published lost the
  controller's count of one NaN pose in 3 of 3 runs (the observer counted it), which is not
  understood yet (docs/reliability.md, issue #13.8).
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
