<?xml version="1.0" encoding="UTF-8" ?>
<!-- The nodes' Fast DDS profile (codesign_ros/nodes/common.py, use_node_transports): each
     participant takes its data on UDP, on the host's interfaces, and announces no shared-memory
     port, so that no other process writes into its memory. Discovery is untouched: with
     ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST it stays on this machine, over UDP. Why:
     docs/robustness.md, "Transport". -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="codesign_ros_udp" is_default_profile="true">
    <rtps>
      <defaultUnicastLocatorList>
        <locator><udpv4/></locator>
      </defaultUnicastLocatorList>
    </rtps>
  </participant>
</profiles>
