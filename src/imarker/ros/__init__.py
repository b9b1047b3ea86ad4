"""ROS 2 front end: the ``imarker`` node and the pure helpers it is built from.

Only :mod:`imarker.ros.node` imports ``rclpy`` (install with ``pip install 'imarker[ros]'``); the
helpers are plain Python/numpy and are shared with the ROS-free bag reader and writer:

- :mod:`imarker.ros.convert`: ``sensor_msgs/Image`` and ``CompressedImage`` <-> numpy, stamps,
  rotation vectors -> quaternions.
- :mod:`imarker.ros.messages`: output messages (PoseArray, MarkerArray, TF, images) built through
  a ``make(typename, **fields)`` factory, so rclpy and rosbags share one implementation.
- :mod:`imarker.ros.sync`: approximate-time pairing of two streams (dual vision).
- :mod:`imarker.ros.params`: ROS parameters <-> :class:`imarker.config.PipelineConfig`.
"""
