<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS (2.14) participant profile for ofc processes.

  Loaded through the FASTRTPS_DEFAULT_PROFILES_FILE environment variable (see
  ofc_nodes/processes.py: ros_environment). Being the default participant profile, every
  rclpy context created by rmw_fastrtps_cpp starts from it.

  Why: with the defaults (5 initial announcements every 100 ms, then one every 3 s) a
  participant that comes up after its peer's initial burst is over can wait up to ~3 s
  before the two discover each other. Ten announcements 50 ms apart, then one every
  0.5 s, bound that wait to about half a second without measurable CPU cost.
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
