# The vector map around the vehicle predicted from one synchronized camera set.

# stamp: the camera set's stamp (the stamp the cameras' images share, within the sync slop).
# frame_id: the output frame, default base_link (REP-103: x forward, y left, z up, metres).
std_msgs/Header header
# Identifies the model that produced the elements (config name and checkpoint digest).
string model_id
# The cameras whose images contributed to this result.
string[] cameras
# Time spent in the network for this set, milliseconds.
float32 inference_ms
# The elements, in descending score order.
MapElement[] elements
