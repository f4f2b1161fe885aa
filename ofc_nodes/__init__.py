"""ROS 2 nodes wrapping the ofc_robot library."""
