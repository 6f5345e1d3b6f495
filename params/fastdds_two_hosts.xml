<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile of clseg for a graph split over two machines (the robot and a trainer host).
     Replace LOCAL_ADDRESS with this machine's address on the link between them and PEER_ADDRESS with
     the other machine's (`./clseg eval --two-hosts` and its test fill them in for a veth pair), then
     point FASTRTPS_DEFAULT_PROFILES_FILE at the file and set ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET and
     the same ROS_DOMAIN_ID on both machines (docs/two_hosts.md).
     - UDP only on the link address (interfaceWhiteList): no traffic on other interfaces or loopback.
     - Discovery by multicast on that interface (as on any LAN: 239.255.0.1, Fast DDS's default) and,
       for networks that drop multicast, unicast to the peer and to this machine (initialPeersList). A discovery server is optional (docs/two_hosts.md).
     - Socket buffers of 4 MB: a checkpoint (4.6 MB) and RGB-D frames cross as many UDP fragments; with
       the kernel's default 208 kB a burst overflows the receive buffer and every lost fragment is
       sent again.
     - The shared-memory transport is for the nodes on the robot only: a machine that should reach the
       other one over the network must not have it (two network namespaces on one machine share
       /dev/shm, so the test's trainer host drops it). -->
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
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
      <interfaceWhiteList><address>LOCAL_ADDRESS</address></interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="clseg_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>clseg_shm</transport_id>
        <transport_id>clseg_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <initialPeersList>
          <locator><udpv4><address>239.255.0.1</address></udpv4></locator>
          <locator><udpv4><address>PEER_ADDRESS</address></udpv4></locator>
          <locator><udpv4><address>LOCAL_ADDRESS</address></udpv4></locator>
        </initialPeersList>
      </builtin>
    </rtps>
  </participant>
</profiles>
