# Parameters of the mapper node (ros2 run maptr_ros mapper --ros-args --params-file ...).
# Descriptions: `ros2 param describe /mapper <name>` or maptr_ros/ros/node_params.py.
# Parameters marked 'run time' change on the running node (ros2 param set); the others are
# read-only once the node runs.
mapper:
  ros__parameters:
    # camera names, a subset of the model's cameras; not given: all of the model's
    # (a model of another rig, maptr-train --rig: list its cameras here, or delete the line)
    cameras: [CAM_FRONT, CAM_FRONT_RIGHT, CAM_FRONT_LEFT, CAM_BACK, CAM_BACK_LEFT, CAM_BACK_RIGHT]
    # sensor_msgs/Image topic pattern
    image_topic: '/{camera}/image_raw'
    # CompressedImage topic pattern
    compressed_topic: '/{camera}/image_raw/compressed'
    # CameraInfo topic pattern
    camera_info_topic: '/{camera}/camera_info'
    # 'raw' (sensor_msgs/Image) or 'compressed' (JPEG/PNG)
    input_type: raw
    # 'auto' (match the publishers: reliable when all are), 'reliable', 'best_effort' or 'sensor_data'
    input_qos: auto
    # model checkpoint; empty: the model shipped in models/
    checkpoint: ''
    # 'auto' (CUDA when present), 'cpu', 'cuda' or 'cuda:N'
    device: auto
    # 'auto', 'fp32', 'bf16' or 'fp16'
    precision: auto
    # 'auto', 'eager', 'compile', 'onnxruntime' or 'reference'
    backend: auto
    # elements scoring below this are not published [0.0, 1.0] (run time)
    score_threshold: 0.3
    # largest stamp spread within a camera set, s [0.0, 1.0] (run time)
    sync_slop: 0.06
    # a camera silent for this long is left out, s [0.01, 60.0] (run time)
    camera_timeout: 0.5
    # frames this far from the other cameras are rejected, s [0.01, 3600.0] (run time)
    max_stamp_skew: 2.0
    # the fewest cameras a set may have [1, 32] (run time)
    min_cameras: 1
    # frame of the output; extrinsics are looked up relative to it at the images' stamp
    output_frame: base_link
    # how long a camera set waits for TF that covers its stamp, s; then the newest [0.0, 10.0]
    tf_timeout: 0.1
    # fixed frame of the ego pose for can_bus; empty: 'map', else 'odom'
    odom_frame: ''
    # give elements ids that persist across sets; false: every id is 0
    tracking: true
    # fixed frame the element tracks live in (ego motion from TF); absent: no compensation
    tracking_frame: odom
    # largest Chamfer distance at which an element continues a track, m [0.01, 100.0]
    tracking_max_chamfer: 1.5
    # sets in a row before a track gets its id [1, 1000]
    tracking_birth_hits: 1
    # sets in a row without a match that end a track [1, 1000]
    tracking_death_misses: 3
    # sets in a row a missed track is still published (below tracking_death_misses) [0, 999]
    tracking_hold_misses: 0
    # weight of a track's previous geometry in the published one; 0: none [0.0, 0.99]
    tracking_smoothing: 0.0
    # publish the elements of tracks without an id yet (id 0)
    tracking_publish_tentative: true
    # (docs/node.md#element-ids: birth_hits 2, death_misses 8, hold_misses 7, smoothing
    # 0.3 and publish_tentative false publish the tracks instead: steadier)
    # publish /hd_map/local_map (needs tracking)
    local_map: false
    # local map: elements kept within this distance, m [1.0, 10000.0]
    local_map_radius: 100.0
    # local map: most elements kept (farthest go) [1, 100000]
    local_map_max_elements: 500
    # rig file: camera names, intrinsics until CameraInfo, mountings TF lacks; empty: the checkpoint's rig
    rig: ''
    # rig calibration YAML instead of TF; empty: extrinsics from TF
    calibration_file: ''
    # seconds between /diagnostics messages [0.05, 60.0] (run time)
    diagnostics_period: 1.0
    # configure and activate at start-up; false: wait for lifecycle transitions
    autostart: true
    # shift every output point forward by this (tests only) [-100.0, 100.0] (run time)
    debug_offset_m: 0.0
