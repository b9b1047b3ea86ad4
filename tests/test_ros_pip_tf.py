"""The node on the pip path: /tf as plain tf2_msgs/TFMessage (no tf2_ros), and the apriltag_ros preset.

A probe node in a private rclpy context (test-specific ROS_DOMAIN_ID, discovery on localhost, as
tests/test_ros_node.py) listens to /tf and to apriltag_ros' ``detections`` topic. tf2_msgs and
apriltag_msgs are the wire-compatible copies scripts/build_imarker_msgs.sh builds for the pip wheels
(or a ROS install's own).
"""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

import scenes as S  # noqa: E402
from apriltag_msgs.msg import AprilTagDetectionArray  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402
import test_ros_node  # noqa: E402
from test_ros_node import assert_pose_matches, cfg_for, image_msg, info_msg  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402

from imarker.rosmsg.params import NodeOptions  # noqa: E402

ros = test_ros_node.ros  # the node + probe harness fixture

DICT = "DICT_APRILTAG_36h11"


def two_tag_scene(ids=(3, 5), seed=0):
    """Two printed AprilTag 36h11 tags side by side at 0.5 m (left half from one scene, right from the other)."""
    left, t_left = S.printed_scene(ids[0], DICT, distance=0.5, angle=15, offset=(-0.1, 0.0), seed=seed)
    right, t_right = S.printed_scene(ids[1], DICT, distance=0.5, angle=-10, offset=(0.1, 0.0), seed=seed + 1)
    img = left.copy()
    img[:, S.W // 2:] = right[:, S.W // 2:]
    return img, {t_left.id: t_left, t_right.id: t_right}


def _listen_tf(ros) -> list:
    out: list = []
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    ros._subs.append(ros.tester.create_subscription(TFMessage, "/tf", out.append, qos))
    return out


def _tf_pose(t):
    from geometry_msgs.msg import Pose

    p = Pose()
    p.position.x, p.position.y, p.position.z = t.translation.x, t.translation.y, t.translation.z
    p.orientation = t.rotation
    return p


def test_probe_node_sees_one_tf_transform_per_posed_marker_with_the_image_frame_id(ros):
    img, truth = two_tag_scene()
    ros.start(cfg_for("printed", **{"marker.dictionary": DICT, "marker.frames": {3: "dock"}}))
    tf = _listen_tf(ros)
    pub_img, pub_info = ros.publisher("image_raw", Image), ros.publisher("camera_info", CameraInfo)
    ros.connect()
    pub_info.publish(info_msg(frame_id="cam_optical"))
    assert ros.spin_until(lambda: ros.node.intrinsics is not None)
    pub_img.publish(image_msg(img, 12.25, frame_id="cam_optical"))
    assert ros.spin_until(lambda: len(tf) >= 1), "no /tf message"
    (msg,) = tf
    assert sorted(t.child_frame_id for t in msg.transforms) == ["dock", "imarker_5"]
    for t in msg.transforms:
        assert t.header.frame_id == "cam_optical" and (t.header.stamp.sec, t.header.stamp.nanosec) == (12, 250_000_000)
        assert_pose_matches(_tf_pose(t.transform), truth[3 if t.child_frame_id == "dock" else 5])


def _run_preset(ros, overrides, seed=4):
    img, truth = two_tag_scene(seed=seed)
    node = ros.start(cfg_for("masking"), NodeOptions(preset="apriltag_ros"), overrides=overrides)
    dets = ros.listen("/detections", AprilTagDetectionArray)
    tf = _listen_tf(ros)
    pub_img, pub_info = ros.publisher("image_rect", Image), ros.publisher("camera_info", CameraInfo)
    ros.connect()
    # the raw camera's K and D are off; the rectified image's model is P (= the scene's K), no distortion
    info = info_msg(frame_id="cam_optical")
    info.k = [float(v) for v in (S.K.matrix * np.diag([1.2, 1.2, 1.0])).reshape(-1)]
    info.d = [0.3, -0.2, 0.0, 0.0, 0.1]
    pub_info.publish(info)
    assert ros.spin_until(lambda: node.intrinsics is not None)
    assert np.allclose(node.intrinsics.matrix, S.K.matrix) and not np.any(node.intrinsics.distortion)
    pub_img.publish(image_msg(img, 3.5, frame_id="cam_optical"))
    assert ros.spin_until(lambda: len(dets) >= 1 and len(tf) >= 1), "no detections or /tf"
    return node, truth, dets[0], {t.child_frame_id: t for t in tf[0].transforms}


def test_apriltag_ros_preset_reads_image_rect_with_p_and_publishes_detections_and_family_id_frames(ros):
    node, truth, arr, frames = _run_preset(ros, {"family": "36h11", "size": 0.07})
    assert node.config.mode.value == "printed" and node.config.marker.dictionary == DICT.upper()
    assert [s.topic_name for s in node.inputs.image_subscriptions] == ["/image_rect"]
    assert arr.header.frame_id == "cam_optical"
    assert sorted((d.family, d.id) for d in arr.detections) == [("tag36h11", 3), ("tag36h11", 5)]
    for d in arr.detections:
        assert np.allclose(np.reshape(d.corners, (4, 2)), truth[d.id].corners, atol=1.5)
    assert sorted(frames) == ["tag36h11:3", "tag36h11:5"]
    for i in (3, 5):
        assert frames[f"tag36h11:{i}"].header.frame_id == "cam_optical"
        assert_pose_matches(_tf_pose(frames[f"tag36h11:{i}"].transform), truth[i])


def test_apriltag_ros_preset_tag_frames_name_and_select_the_tags_as_apriltag_ros_does(ros):
    node, truth, arr, frames = _run_preset(ros, {"family": "tag36h11", "size": 0.05, "tag.ids": [5], "tag.frames": ["shelf"],
                                                 "tag.sizes": [0.07], "detector.decimate": 1.0, "max_hamming": 0})
    assert [(d.family, d.id) for d in arr.detections] == [("tag36h11", 5)]  # tag 3 is not in tag.ids
    assert node.set_parameters([Parameter("detector.decimate", value=2)])[0].successful  # an integer for a double
    assert node.config.recognition.decimate == 2.0
    assert not node.set_parameters([Parameter("z_up", value=False)])[0].successful
    assert not node.set_parameters([Parameter("size", value=0.1)])[0].successful  # read-only, as in apriltag_ros
    assert sorted(frames) == ["shelf"]
    assert_pose_matches(_tf_pose(frames["shelf"].transform), truth[5])  # tag.sizes: 0.07 m, not size's 0.05


def test_apriltag_ros_preset_refuses_tag_frames_that_do_not_match_tag_ids(ros):
    from imarker.types import ImarkerError

    with pytest.raises(ImarkerError, match=r"tag.frames must give one entry per tag.ids \(2\) or none, got 1"):
        ros.start(cfg_for("masking"), NodeOptions(preset="apriltag_ros"),
                  overrides={"tag.ids": [1, 2], "tag.frames": ["a"]})
