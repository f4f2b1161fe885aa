<?xml version="1.0" encoding="UTF-8"?>
<!--
  The Fast DDS (2.14) profile that ofc shipped before issue #13.8, for bench/kill_stall.py
  --old-transport: the discovery timing of ofc_nodes/fastdds_profile.xml and nothing else,
  used with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, where rmw_fastrtps_cpp (8.4) sets the
  transports itself: Fast DDS shared memory (healthy_check_timeout_ms 1000 ms) and UDPv4.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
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
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
