<?xml version="1.0" encoding="UTF-8"?>
<!--
  FREE bench's Fast DDS defaults (free_common.dds): every process of a bench graph and its
  front end load this file unless FASTRTPS_DEFAULT_PROFILES_FILE / FASTDDS_DEFAULT_PROFILES_FILE
  is already set.

  heartbeatPeriod: a reliable writer sends a HEARTBEAT this often; a reader acknowledges only in
  reply to one.  Fast DDS's default is 3 s, so every wait for acknowledgement (the experiment's
  commands, a stopping node's flush, a recorder's drain) took up to 3 s however idle the machine
  (measured: 3.005 s for a single sample acknowledged by a reader on the same host; 0.002-0.11 s
  with 100 ms).  The cost is one small packet per reliable writer and matched reader per 100 ms
  while samples are unacknowledged.

  leaseAnnouncement: a participant re-announces itself this often (Fast DDS: 3 s).  A new
  participant that missed the first announcements of a peer (a loaded machine, a peer starting
  at the same moment) found it only at the next one: measured on one host, 1 start in 8 saw its
  peer's subscription after 3.3 s instead of 0.3-0.4 s; with 0.5 s, 8 in 8 within 0.43 s.  It
  also bounds how long the check for another bench on the domain must listen
  (free_bringup.graph.liveness.find_other_bench: three periods).  The lease itself (how long a
  silent participant is kept) stays at Fast DDS's 20 s.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="free_bench_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="free_bench_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
