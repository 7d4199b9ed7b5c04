<?xml version="1.0" encoding="UTF-8"?>
<!-- par4's Fast DDS defaults for every discovery range but LOCALHOST (see par4_msgs_py.runtime
     .middleware_defaults; fastdds_localhost.xml is this file for that range). Only what ROS QoS
     cannot say: rmw_fastrtps applies every ROS QoS setting on top of this profile. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <!-- UDP alone, no shared memory. Fast DDS's shared-memory transport opens a peer's port the
       first time it sends there and checks that the peer's listener is alive; a check that finds
       it not yet verified sleeps a third of the 1 s health-check timeout, 333 ms, and the node's
       writes wait for it. The controller's commands stopped for 290-345 ms that way at some
       real-time starts (bench/bench_safety.py), long enough to trip the bridge's 15 ms
       watchdog. -->
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>par4_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="par4_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>par4_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
  <!-- A reliable writer learns that its readers have a sample only from their answer to its next
       heartbeat. Fast DDS's default period is 3 s, so a node's last samples stayed unacknowledged
       for up to 3 s after a burst, and a bounded hand-over at a stop (the plant's last state and
       torque off to the recorder, the fault schedule) timed out instead of confirming. 100 ms
       also repairs a lost sample 30 times sooner. -->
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
