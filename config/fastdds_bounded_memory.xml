<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for a monitor on a network where a publisher may flood joint_states with
  large messages (docs/reliability.md, "Memory under a flood"). The monitor command applies it
  unless either variable below is already set (set RMW_FASTRTPS_USE_QOS_FROM_XML=0 to opt out).

  rmw_fastrtps keeps each slot of a reader's history (joint_states: depth 1000) at the largest
  message it has held (PREALLOCATED_WITH_REALLOC), so a flood of 2,000-name messages grows the
  process by tens of MB. DYNAMIC frees each message once it is taken. Use it with:

    export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix singularity_monitor)/share/singularity_monitor/config/fastdds_bounded_memory.xml
    export RMW_FASTRTPS_USE_QOS_FROM_XML=1

  (the second variable lets the profile's memory policy stand; the QoS set in code - depth,
  reliability, durability - still apply). Writers keep rmw_fastrtps's own choices
  (PREALLOCATED_WITH_REALLOC, no data sharing), which that variable would otherwise drop.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <data_reader profile_name="singularity_monitor_readers" is_default_profile="true">
      <historyMemoryPolicy>DYNAMIC</historyMemoryPolicy>
      <qos><data_sharing><kind>OFF</kind></data_sharing></qos>
    </data_reader>
    <data_writer profile_name="singularity_monitor_writers" is_default_profile="true">
      <historyMemoryPolicy>PREALLOCATED_WITH_REALLOC</historyMemoryPolicy>
      <qos><data_sharing><kind>OFF</kind></data_sharing></qos>
    </data_writer>
  </profiles>
</dds>
