# Sourced by rig.sh and test.sh: keep DDS on loopback with the package's Fast DDS
# profile. ROS_AUTOMATIC_DISCOVERY_RANGE must be SYSTEM_DEFAULT: LOCALHOST would
# make rmw_fastrtps open 0.0.0.0 next to the profile's transports.
export FASTRTPS_DEFAULT_PROFILES_FILE="$ROOT/blade_osc/dds/fastdds-loopback.xml"
export FASTDDS_DEFAULT_PROFILES_FILE="$FASTRTPS_DEFAULT_PROFILES_FILE"
export ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT
export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
unset ROS_LOCALHOST_ONLY ROS_STATIC_PEERS ROS_DISCOVERY_SERVER ROS_SUPER_CLIENT \
      FASTDDS_ENVIRONMENT_FILE BLADE_OSC_DDS
