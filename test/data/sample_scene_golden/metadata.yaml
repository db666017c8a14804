rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 19500000000
  files:
  - duration:
      nanoseconds: 19500000000
    message_count: 80
    path: sample_scene_golden.mcap
    starting_time:
      nanoseconds_since_epoch: 1532400000000000000
  message_count: 80
  relative_file_paths:
  - sample_scene_golden.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1532400000000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 40
    topic_metadata:
      name: /hd_map/elements
      offered_qos_profiles: []
      serialization_format: cdr
      type: maptr_msgs/msg/MapElementArray
      type_description_hash: 
        RIHS01_81a1ea0c161d32ce5330a8ca6bdd1b3720ba753e1dd5a2243cfc595ba6bc0dea
  - message_count: 40
    topic_metadata:
      name: /hd_map/markers
      offered_qos_profiles: []
      serialization_format: cdr
      type: visualization_msgs/msg/MarkerArray
      type_description_hash: 
        RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf
  version: 9
