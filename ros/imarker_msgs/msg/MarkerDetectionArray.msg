# All markers detected in one frame; published for every processed frame, possibly empty.

# The input image's header (stamp and frame_id; an empty frame_id is replaced by camera_frame).
std_msgs/Header header

# Reveal mode the frame was processed with (masking, thresholding, temporal, spatial, printed).
string mode

# True when poses could be computed for this frame (intrinsics known and matching the image size).
bool calibrated

# Why the frame produced no detection attempt (e.g. first frame of a temporal stream); "" otherwise.
string skipped

MarkerDetection[] detections

# One entry per bundle of map.file with a pose in this frame (empty without a map or calibration).
BundleDetection[] bundles
