# One decoded iMarker in one frame.

# Marker id in its dictionary.
int32 id

# OpenCV dictionary name, e.g. DICT_4X4_50, DICT_APRILTAG_36h11.
string dictionary

# Corners in pixels of the input image (x right, y down; z = 0), in the marker's own order:
# top-left, top-right, bottom-right, bottom-left of the unmirrored marker (as apriltag_msgs).
geometry_msgs/Point[4] corners

# Mean of the four corners, pixels.
geometry_msgs/Point centre

# The marker was decoded from its mirror image (seen through a reflection, or a rear-view CSR print).
bool mirrored

# The marker was decoded white-on-black (the reflective cells formed the white cells).
bool inverted

# Decode confidence, measured on the image the corners were refined on (imarker.recognition.decode_confidence):
# code bits read wrong at these corners against the code of id (as apriltag_msgs' hamming; OpenCV's read
# corrects up to its dictionary's capacity without saying so); -1 = not measured.
int32 hamming
# The worst code cell's distance from the black/white threshold, toward the side the code expects, over half
# the black/white contrast: 1 = every cell clear, 0 = a cell at or past the threshold; -1 = not measured.
# (apriltag_msgs' decision_margin is a per-class mean in grey levels, not normalised.)
float32 decision_margin

# Marker side length used for the pose, metres (marker.size or marker.sizes[id]).
float64 size

# Empty when the camera is not calibrated (no camera_info K, no camera file) or the image size
# does not match camera_info; else exactly one pose.
MarkerPose[<=1] pose
