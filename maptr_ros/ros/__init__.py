"""The ROS side of maptr_ros: camera synchronisation, message conversion and the mapper node.

Only ``maptr_ros.ros.node`` imports rclpy; the other modules use message types alone, so
they also serve the bag tools and run in tests without a ROS graph.
"""
