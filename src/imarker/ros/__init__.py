"""ROS 2 front end: the ``imarker`` node (:mod:`imarker.ros.node`).

Only :mod:`imarker.ros.node` imports ``rclpy`` (install with ``pip install 'imarker[ros]'`` and
build ``imarker_msgs``, see ``docs/ros.md``). It builds on the ROS-free message and parameter
layer (:mod:`imarker.rosmsg`, shared with the bag reader and writer, the CLI and the GUI) and the
one stream pairer (:mod:`imarker.pairing`); it imports no other front end.
"""
