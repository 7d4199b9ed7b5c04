<?xml version="1.0" encoding="UTF-8"?>
<!-- par4's Fast DDS defaults (see par4_msgs_py.runtime.middleware_defaults). Only what ROS QoS
     cannot say: rmw_fastrtps applies every ROS QoS setting on top of this profile. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <!-- A reliable writer learns that its readers have a sample only from their answer to its next
       heartbeat. Fast DDS's default period is 3 s, so a node's last samples stayed unacknowledged
       for up to 3 s after a burst, and a bounded hand-over at a stop (the plant's last state and
       torque off to the recorder, the fault schedule) timed out instead of confirming. 100 ms
       also repairs a lost sample 30 times sooner. -->
  <publisher profile_name="par4_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </publisher>
</profiles>
