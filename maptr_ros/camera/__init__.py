"""Camera geometry and preprocessing: numpy only, shared by the network's inputs, the data
tools, the ROS node and the bag tools.

* ``preprocess``: fitting, normalising and padding camera images, ``lidar2img`` matrices
  (``CameraView``, ``camera_set_inputs``).
* ``nuscenes_rig``: the nuScenes camera names and the rig's default intrinsics/extrinsics.
* ``rig_calibration``: the node's camera calibration file (YAML, ``safe_load``).
"""
