<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS (2.14) participant profile for ofc processes on one host: UDPv4 on the loopback
  interface only, no shared memory.

  Loaded through FASTRTPS_DEFAULT_PROFILES_FILE with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT
  (ofc_nodes/tools/processes.py: ros_environment). Being the default participant profile, every rclpy
  context created by rmw_fastrtps_cpp starts from it. Not with LOCALHOST: under LOCALHOST,
  rmw_fastrtps_cpp (8.4) adds its own shared-memory and UDP transports to these, and the
  shared memory is what this profile leaves out.

  No shared memory: a Fast DDS writer that opens a reader's shared-memory port checks it, in
  the publishing thread, until every listener on it has answered, sleeping a third of
  healthy_check_timeout_ms (1000 ms) between tries, for up to the whole timeout. A killed or
  frozen reader, or a fresh one, held the plant's and the controller's publish calls for
  333 ms to a second (issue #13.8, docs/reliability.md). Over UDP a send never waits for a
  reader.

  On this host only, as LOCALHOST: the only interface is the loopback, no multicast (the
  unicast metatraffic locator below prevents the default multicast one), and participants
  find each other through the initial peer 127.0.0.1 (up to 32 per domain).

  Discovery: with the defaults (5 initial announcements every 100 ms, then one every 3 s) a
  participant that comes up after its peer's initial burst is over can wait up to ~3 s
  before the two discover each other. Ten announcements 50 ms apart, then one every 0.5 s,
  bound that wait to about half a second without measurable CPU cost.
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
    <participant profile_name="ofc_localhost" is_default_profile="true">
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
