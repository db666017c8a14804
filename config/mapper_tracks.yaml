# The mapper publishing its tracks instead of each set's raw elements: steadier output for
# planners (its figures on the sample bag: docs/node.md#element-ids). Use beside the defaults:
#   ros2 run maptr_ros mapper --ros-args --params-file config/mapper.yaml --params-file config/mapper_tracks.yaml
# An element gets its id (and is published) from its second set on; a missed track stays
# published for up to 7 sets at its last geometry; geometry is smoothed over sets.
mapper:
  ros__parameters:
    tracking: true
    tracking_birth_hits: 2
    tracking_death_misses: 8
    tracking_hold_misses: 7
    tracking_smoothing: 0.3
    tracking_publish_tentative: false
