"""End-to-end latency through the ROS 2 node: image publish stamp -> PoseArray received.

Runs the node and a publisher/listener in one process on localhost (own ROS_DOMAIN_ID), feeds
simulated 1024x768 frames one at a time (each waits for its PoseArray) and prints median and p95
latency per mode, with the pipeline's own processing time for comparison.

    python benchmarks/ros_latency.py [--frames 40]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from geometry_msgs.msg import PoseArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402

from imarker.config import PipelineConfig, with_overrides  # noqa: E402
from imarker.rosmsg.convert import image_fields  # noqa: E402
from imarker.ros.node import ImarkerNode  # noqa: E402
from imarker.rosmsg.params import NodeOptions  # noqa: E402
from imarker.sources import open_source  # noqa: E402

SETUPS = {
    "masking": "sim:setup=static,variant=visible",
    "thresholding": "sim:setup=static,variant=uv",
    "temporal": "sim:setup=dynamic,variant=visible",
    "spatial": "sim:setup=dual,variant=visible",
}


def _image(img, stamp) -> Image:
    msg = Image(**{k: v for k, v in image_fields(img).items()})
    msg.header.stamp = stamp
    msg.header.frame_id = "cam"
    return msg


def run(mode: str, frames: int, ctx) -> tuple[list[float], float, int]:
    node = ImarkerNode(with_overrides(PipelineConfig(), {"mode": mode}), NodeOptions(publish_tf=False), context=ctx)
    tester = rclpy.create_node("bench", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(tester)
    got: list[tuple[float, PoseArray]] = []
    tester.create_subscription(PoseArray, "/imarker/poses", lambda m: got.append((time.time(), m)), 10)
    prefixes = ("left/", "right/") if mode == "spatial" else ("",)
    img_pubs = [tester.create_publisher(Image, f"{p}image_raw", 10) for p in prefixes]
    info_pub = tester.create_publisher(CameraInfo, f"{prefixes[0]}camera_info", 10)
    src = open_source(f"{SETUPS[mode]},frames={frames},width=1024,height=768")
    k = src.intrinsics
    while not (all(p.get_subscription_count() for p in img_pubs) and info_pub.get_subscription_count()):
        ex.spin_once(timeout_sec=0.05)
    info = CameraInfo(width=k.width, height=k.height, k=list(k.matrix.reshape(-1)), d=list(k.distortion),
                      p=list(np.hstack([k.matrix, np.zeros((3, 1))]).reshape(-1)))
    info_pub.publish(info)
    while node.intrinsics is None:
        ex.spin_once(timeout_sec=0.05)
    latencies, detected = [], 0
    for frame in src:
        stamp = node.get_clock().now().to_msg()
        t_pub = stamp.sec + stamp.nanosec * 1e-9
        n = len(got)
        for pub, img in zip(img_pubs, [frame.image, frame.second] if frame.second is not None else [frame.image]):
            pub.publish(_image(img, stamp))
        end = time.monotonic() + 5
        while len(got) == n and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
        if len(got) > n:
            latencies.append((got[-1][0] - t_pub) * 1000.0)
            detected += bool(got[-1][1].poses)
    proc = statistics.median(float(v) for v in node._process_ms) if node._process_ms else float("nan")
    ex.shutdown()
    node.destroy_node()
    tester.destroy_node()
    src.close()
    return latencies, proc, detected


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=40)
    args = ap.parse_args()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=1 + os.getpid() % 100)
    try:
        print(f"{'mode':<13} {'frames':>6} {'median ms':>10} {'p95 ms':>8} {'callback ms':>12} {'with pose':>9}")
        for mode in SETUPS:
            lat, proc, det = run(mode, args.frames, ctx)
            p95 = float(np.percentile(lat, 95)) if lat else float("nan")
            print(f"{mode:<13} {len(lat):>6} {statistics.median(lat):>10.1f} {p95:>8.1f} {proc:>12.1f} {det:>9}")
    finally:
        rclpy.shutdown(context=ctx)


if __name__ == "__main__":
    main()
