# A four-camera robot (maptr_ros rig file, maptr_ros/camera/rig_calibration.py): an example
# of a rig unlike nuScenes' (docs/data.md "Rigs"). Cameras 0.9-0.95 m above the ground, tilted
# down 10-12 degrees: a 90-degree front camera, 110-degree side cameras, a 70-degree rear
# camera, 960x600 pixels each. Poses are camera optical frame (x right, y down, z forward) to
# base_link (x forward, y left, z up; its origin on the ground); rotations are (w, x, y, z).
# The cameras' order is the network's camera order. No bev_frame: a model trained for this
# rig predicts in base_link's grid (maptr_ros/camera/bev_frame.py, BASE_LINK_BEV).
frame_id: base_link
cameras:
  cam_front:
    translation: [0.45, 0.0, 0.95]
    rotation: [0.4545194777, -0.5416752204, 0.5416752204, -0.4545194777]
    frame_id: cam_front_optical_frame
    intrinsics:
    - [480.000, 0.0, 479.5]
    - [0.0, 480.000, 299.5]
    - [0.0, 0.0, 1.0]
    width: 960
    height: 600
  cam_left:
    translation: [0.1, 0.28, 0.9]
    rotation: [0.6293203910, -0.7771459615, 0.0, 0.0]
    frame_id: cam_left_optical_frame
    intrinsics:
    - [336.100, 0.0, 479.5]
    - [0.0, 336.100, 299.5]
    - [0.0, 0.0, 1.0]
    width: 960
    height: 600
  cam_right:
    translation: [0.1, -0.28, 0.9]
    rotation: [0.0, 0.0, 0.7771459615, -0.6293203910]
    frame_id: cam_right_optical_frame
    intrinsics:
    - [336.100, 0.0, 479.5]
    - [0.0, 336.100, 299.5]
    - [0.0, 0.0, 1.0]
    width: 960
    height: 600
  cam_rear:
    translation: [-0.4, 0.0, 0.95]
    rotation: [0.4545194777, -0.5416752204, -0.5416752204, 0.4545194777]
    frame_id: cam_rear_optical_frame
    intrinsics:
    - [685.511, 0.0, 479.5]
    - [0.0, 685.511, 299.5]
    - [0.0, 0.0, 1.0]
    width: 960
    height: 600
