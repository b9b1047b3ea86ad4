# 6DoF pose of one marker: the marker frame in the image (camera optical) frame.
# Marker frame: origin at the marker centre, x right, y up, z out of the marker face (OpenCV/ArUco).

geometry_msgs/Pose pose

# RMS distance between the detected corners and the projected model corners, pixels.
float32 reprojection_error_px

# Ratio of the best to the second-best planar (IPPE) solution's reprojection error:
# 0 = unambiguous, near 1 = the two mirror-flipped poses fit equally well (treat the pose with care).
float32 ambiguity

# Row-major 6x6 covariance of pose in geometry_msgs/PoseWithCovariance's layout: (x, y, z) in m, then
# rotation about the image frame's x, y, z axes in rad (m^2, rad^2), from the corner noise through the
# pose solution's Jacobian (marker.corner_noise_px; a bundle's from its fit); every element infinite
# when not estimated. geometry_msgs/PoseWithCovariance(pose=pose, covariance=covariance) is the ROS type.
float64[36] covariance
