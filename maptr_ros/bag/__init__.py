"""Bag tools: nuScenes to rosbag2, replay through the node, offline runs, regression checks."""
