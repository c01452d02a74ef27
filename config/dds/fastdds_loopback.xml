<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile that keeps every DDS socket on the loopback interface (127.0.0.1): no multicast,
  no built-in transports, UDPv4 limited to 127.0.0.1, plus shared memory between local processes.
  No defaultUnicastLocatorList: set, it would be the only user-data locator announced (UDP), and
  topic data between processes of this host would go over loopback UDP instead of shared memory.
  Without it, each transport announces its own: SHM, and UDPv4 on the whitelisted 127.0.0.1 only.
  Measured (bench_node 40 s, 1 kHz joint_states + robot_state): node CPU 37.2 % vs 41.6 %, topic
  latency p99 moving 3.59 vs 4.30 ms.
  Use with FASTRTPS_DEFAULT_PROFILES_FILE=<this file>, ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT
  and RMW_IMPLEMENTATION=rmw_fastrtps_cpp (the Makefile and test/conftest.py set all three).
  Fast DDS 2.14 (Jazzy) reads the FASTRTPS_ variable name.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
        <!-- Initial peers are probed on the ports of participant ids 0..15 of the domain, so that
             up to 16 participants on this host and domain find each other without multicast. -->
        <maxInitialPeersRange>16</maxInitialPeersRange>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="rci_loopback" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>udp_loopback</transport_id>
          <transport_id>shm</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
