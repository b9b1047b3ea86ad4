"""ROS message conversion without ROS: the layer below the bag sources, the bag writer and the node.

- :mod:`imarker.rosmsg.convert`: ``sensor_msgs/Image`` and ``CompressedImage`` <-> numpy, stamps, poses in another frame,
  rotation vectors -> quaternions.
- :mod:`imarker.rosmsg.params`: ROS parameters and params files <-> :class:`imarker.config.PipelineConfig`.
- :mod:`imarker.rosmsg.messages`: output messages (PoseArray, MarkerArray, TF, images and the
  ``imarker_msgs`` detections) built through a ``make(typename, **fields)`` factory, so rclpy and
  rosbags share one implementation.
- :mod:`imarker.rosmsg.calibration`: the node's calibration (camera_info's or the camera file's),
  fitted to each image size.
- :mod:`imarker.rosmsg.diagnostics`: what the node reports on ``/diagnostics``, and errors logged once.

Works on any object with the messages' fields; imports neither rclpy nor rosbags.
"""
