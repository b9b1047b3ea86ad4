"""ROS 2 front end: the ``imarker`` node (:mod:`imarker.ros.node`).

The node (:class:`imarker.ros.node.ImarkerNode`) joins three adapters: :mod:`imarker.ros.parameters`
(declaring the parameters), :mod:`imarker.ros.inputs` (image and camera_info subscriptions) and
:mod:`imarker.ros.publishers` (every output). Only these modules import ``rclpy`` (install with
``pip install 'imarker[ros]'`` and build ``imarker_msgs``, see ``docs/ros.md``), the three
adapters lazily. They build on the ROS-free message, parameter, calibration and diagnostics layer
(:mod:`imarker.rosmsg`, shared with the bag reader and writer, the CLI and the GUI) and the one
stream pairer (:mod:`imarker.pairing`); they import no other front end.
"""
