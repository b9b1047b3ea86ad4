# One marker map (bundle, map.file) seen in one frame: its pose from all its visible members' corners.

# Bundle name and TF frame, as in the map file.
string name
string frame

# Member ids whose corners gave the pose; visible members left out as outliers.
int32[] members
int32[] rejected

# The bundle frame in the image (camera optical) frame, per frame (raw), with its RMS reprojection error
# over the members' corners and the IPPE ambiguity of its seed.
MarkerPose pose

# The tracked pose (flip rejection and the constant-velocity filter) when tracking is on; else empty.
# ~/bundle_<name>/pose and the bundle's TF frame carry this one when present, else pose.
MarkerPose[<=1] tracked_pose

# Row-major 6x6 covariance of the raw pose's (rx, ry, rz, tx, ty, tz): OpenCV's rotation vector and
# translation of the bundle in the image frame, rad^2 and m^2; every element infinite when it could not
# be estimated (fewer than 4 corners).
float64[36] covariance
