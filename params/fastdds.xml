<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile of clseg: a shared-memory transport with segments large enough for whole
     640x480 probability, RGB-D and checkpoint messages (the default 512 kB segment fragments them),
     plus UDP for peers on other machines. Loaded through FASTRTPS_DEFAULT_PROFILES_FILE by ./clseg. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>clseg_shm</transport_id>
      <type>SHM</type>
      <segment_size>67108864</segment_size>
      <maxMessageSize>16777216</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>clseg_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="clseg_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>clseg_shm</transport_id>
        <transport_id>clseg_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
