# 6DoF pose of one marker: the marker frame in the image (camera optical) frame.
# Marker frame: origin at the marker centre, x right, y up, z out of the marker face (OpenCV/ArUco).

geometry_msgs/Pose pose

# RMS distance between the detected corners and the projected model corners, pixels.
float32 reprojection_error_px

# Ratio of the best to the second-best planar (IPPE) solution's reprojection error:
# 0 = unambiguous, near 1 = the two mirror-flipped poses fit equally well (treat the pose with care).
float32 ambiguity
