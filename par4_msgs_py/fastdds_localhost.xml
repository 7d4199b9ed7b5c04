<?xml version="1.0" encoding="UTF-8"?>
<!-- fastdds_profile.xml for ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (see par4_msgs_py.runtime
     .middleware_defaults). For that range rmw_fastrtps sets the participant's transports itself,
     shared memory included, and ignores a profile's; so a par4 node is started with the range
     SYSTEM_DEFAULT and this profile, which does what rmw_fastrtps does for LOCALHOST (discovery
     by unicast only, from 127.0.0.1, over up to 32 participants a host; no multicast) with UDP
     alone, as fastdds_profile.xml says why. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>par4_udp_localhost</transport_id>
      <type>UDPv4</type>
      <maxInitialPeersRange>32</maxInitialPeersRange>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="par4_participant_localhost" is_default_profile="true">
    <rtps>
      <builtin>
        <!-- a unicast locator of its own keeps Fast DDS from adding its multicast one -->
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
        <transport_id>par4_udp_localhost</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
  <!-- The NACK suppression: a sample sent to a reliable reader in another process is "underway"
       until this timer expires (Fast DDS's default 0: at once). Every sample sent with the timer
       idle restarts it, which wakes Fast DDS's event thread: one wake-up per sample to the
       recorder, five a period in lockstep. At 10 ms a wake-up covers every sample of those 10 ms;
       a lost sample is asked for again at most 10 ms later. The composed lockstep loop spent
       6-17 % less CPU (README, Benchmarks, "The lockstep figure with its bag"). -->
  <publisher profile_name="par4_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
      <nackSupressionDuration>
        <sec>0</sec>
        <nanosec>10000000</nanosec>
      </nackSupressionDuration>
    </times>
  </publisher>
</profiles>
