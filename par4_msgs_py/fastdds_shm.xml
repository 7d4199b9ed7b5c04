<?xml version="1.0" encoding="UTF-8"?>
<!-- fastdds_profile.xml with Fast DDS's own transports, shared memory included, for the nodes of a
     lockstep run (PAR4_SHARED_MEMORY=1, which `par4 launch` sets for them; see
     par4_msgs_py.runtime.middleware_defaults). A lockstep run has no deadline: a 333 ms hold in
     the shared-memory transport costs it only time, and UDP alone cost `par4 experiment` 4 %. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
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
