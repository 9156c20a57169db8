<?xml version="1.0" encoding="UTF-8"?>
<!-- The real ROS 2 peer's Fast DDS participant, kept on this machine: one UDPv4 transport allowed
     only on 127.0.0.1, no builtin transports (no shared memory, no default interfaces), unicast
     discovery with 127.0.0.1 as the initial peer. Loaded through FASTDDS_DEFAULT_PROFILES_FILE
     (Fast DDS 3, ROS 2 Kilted) and FASTRTPS_DEFAULT_PROFILES_FILE (Fast DDS 2, ROS 2 Jazzy). -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>loopback_udp</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="dse_test_loopback" is_default_profile="true">
      <rtps>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports>
          <transport_id>loopback_udp</transport_id>
        </userTransports>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
        <defaultUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </defaultUnicastLocatorList>
      </rtps>
    </participant>
  </profiles>
</dds>
