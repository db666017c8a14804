"""maptr_ros: online vectorized HD-map construction (MapTR) as a ROS 2 package."""

__version__ = "0.1.0"
