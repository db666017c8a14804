# One vectorized HD-map element predicted by maptr_ros (MapTR).

# Class ids (maptr_ros.classes.MapClass).
uint8 DIVIDER=0
uint8 PED_CROSSING=1
uint8 BOUNDARY=2

# Track id, stable across frames for the same physical element while the node's tracker
# (parameter tracking) follows it: ids start at 1, are never reused within a run and never
# pass from one class to another. 0: no id (tracking off, or a track not yet confirmed).
uint32 id
# One of the class ids above.
uint8 class_id
# Class name: "divider", "ped_crossing" or "boundary".
string label
# Confidence in [0, 1]; 1.0 for ground truth.
float32 score
# True for a polygon: the last point connects back to the first (the first point is not
# repeated at the end). False for an open polyline.
bool closed
# Vertices in metres, in the frame of the enclosing MapElementArray's header (z = ground).
geometry_msgs/Point[] points
