"""The ROS side of maptr_ros: camera synchronisation, message conversion and the mapper node.

Only the node's own modules import rclpy: ``node`` (the node), ``node_params`` (its
parameter table), ``qos_match`` (its input subscriptions) and ``tf_listener`` (its TF
listener). The others use message types alone (``tf_buffer``, ``extrinsics``, ``ego_pose``,
``camera_health``, ``mailbox``, ``pipeline``, ...), so they also serve the bag tools and run
in tests without a ROS graph.
"""
