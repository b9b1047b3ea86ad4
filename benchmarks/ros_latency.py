"""End-to-end latency through the ROS 2 node, and frame delivery per QoS at full size.

Part 1 (latency): the node and a publisher/listener in one process on localhost (own
ROS_DOMAIN_ID) get simulated 1024x768 frames one at a time (each waits for its PoseArray); prints
median and p95 latency per mode, with the node's own callback time for comparison.

Part 2 (delivery): a publisher in a separate process (as a camera driver is) sends ``--burst``
1024x768 bgr8 frames at ``--rate`` Hz with a best-effort or a reliable publisher; the node
subscribes with each ``qos_profile``; prints the fraction of frames that reached
``~/detections`` and their latency (stamp -> received; one machine, one clock).

    python benchmarks/ros_latency.py [--frames 40] [--burst 30] [--rate 10]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from geometry_msgs.msg import PoseArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402

from imarker.config import PipelineConfig, with_overrides  # noqa: E402
from imarker.ros.node import ImarkerNode  # noqa: E402
from imarker.rosmsg.convert import image_fields  # noqa: E402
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
    proc_ms = node.diagnostics.processing_ms  # the frames since the last /diagnostics period
    proc = statistics.median(proc_ms) if proc_ms else float("nan")
    ex.shutdown()
    node.destroy_node()
    tester.destroy_node()
    src.close()
    return latencies, proc, detected


def publish(reliability: str, frames: int, rate: float, domain: int) -> None:
    """Child process: a camera-driver-like publisher of 1024x768 bgr8 frames (and camera_info)."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("bench_camera", context=ctx)
    rel = ReliabilityPolicy.BEST_EFFORT if reliability == "best_effort" else ReliabilityPolicy.RELIABLE
    qos = QoSProfile(depth=5, reliability=rel)
    pub = node.create_publisher(Image, "image_raw", qos)
    info_pub = node.create_publisher(CameraInfo, "camera_info", qos)
    src = open_source(f"{SETUPS['masking']},frames={frames},width=1024,height=768")
    k = src.intrinsics
    info = CameraInfo(width=k.width, height=k.height, k=list(k.matrix.reshape(-1)), d=list(k.distortion),
                      p=list(np.hstack([k.matrix, np.zeros((3, 1))]).reshape(-1)))
    end = time.monotonic() + 10
    while pub.get_subscription_count() == 0 and time.monotonic() < end:
        time.sleep(0.05)
    time.sleep(0.5)  # the subscription side finishes matching too
    for frame in src:
        info_pub.publish(info)
        pub.publish(_image(frame.image, node.get_clock().now().to_msg()))
        time.sleep(1.0 / rate)
    time.sleep(1.0)
    node.destroy_node()
    rclpy.shutdown(context=ctx)


def delivery(profile: str, reliability: str, frames: int, rate: float, ctx, domain: int) -> tuple[int, list[float]]:
    """(frames delivered to ~/detections, latencies ms) for one subscription profile and publisher QoS."""
    from imarker_msgs.msg import MarkerDetectionArray

    node = ImarkerNode(with_overrides(PipelineConfig(), {"mode": "masking"}),
                       NodeOptions(publish_tf=False, qos_profile=profile), context=ctx)
    tester = rclpy.create_node("bench_listener", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(tester)
    got: list[float] = []

    def on_det(msg) -> None:
        got.append((time.time() - (msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)) * 1000.0)

    tester.create_subscription(MarkerDetectionArray, "/imarker/detections", on_det, 50)
    child = subprocess.Popen([sys.executable, __file__, "--publish", reliability, "--burst", str(frames),
                              "--rate", str(rate), "--domain", str(domain)])
    while child.poll() is None:
        ex.spin_once(timeout_sec=0.01)
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.01)
    ex.shutdown()
    node.destroy_node()
    tester.destroy_node()
    return len(got), got


def _stats(lat: list[float]) -> str:
    if not lat:
        return f"{'-':>10} {'-':>8}"
    return f"{statistics.median(lat):>10.1f} {float(np.percentile(lat, 95)):>8.1f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=40, help="frames per mode for the latency table")
    ap.add_argument("--burst", type=int, default=30, help="frames per QoS combination for the delivery table")
    ap.add_argument("--rate", type=float, default=10.0, help="publish rate of the delivery test, Hz")
    ap.add_argument("--publish", choices=["best_effort", "reliable"], help=argparse.SUPPRESS)
    ap.add_argument("--domain", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--skip-latency", action="store_true", help="only the delivery table")
    args = ap.parse_args()
    if args.publish:
        publish(args.publish, args.burst, args.rate, args.domain)
        return
    domain = 1 + os.getpid() % 100
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    try:
        if not args.skip_latency:
            print(f"{'mode':<13} {'frames':>6} {'median ms':>10} {'p95 ms':>8} {'callback ms':>12} {'with pose':>9}")
            for mode in SETUPS:
                lat, proc, det = run(mode, args.frames, ctx)
                print(f"{mode:<13} {len(lat):>6} {_stats(lat)} {proc:>12.1f} {det:>9}")
        print(f"\n1024x768 bgr8 from another process, {args.burst} frames at {args.rate:g} Hz")
        print(f"{'publisher':<12} {'qos_profile':<12} {'delivered':>9} {'median ms':>10} {'p95 ms':>8}")
        for reliability in ("best_effort", "reliable"):
            for profile in ("sensor_data", "reliable"):
                n, lat = delivery(profile, reliability, args.burst, args.rate, ctx, domain)
                print(f"{reliability:<12} {profile:<12} {n:>4}/{args.burst:<4} {_stats(lat)}")
    finally:
        rclpy.shutdown(context=ctx)


if __name__ == "__main__":
    main()
