"""Transport benchmark: a 640x480, k=3 ClassProbabilities message between two processes over DDS.

This process publishes the message, a relay node in a second process (started by the graph
launcher) sends it back, this process receives and deserialises it. Prints the round-trip latency
(median, p95) over ping-pong exchanges, one message in flight, and the throughput with a window
of messages in flight.

    ./clseg bench transport [--messages 300] [--height 480 --width 640 --k 3]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.serialization import serialize_message
import yaml
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from clseg_msgs.msg import ClassProbabilities
from clseg_tools.launcher import GraphRunner, load_graph


def make_message(h: int, w: int, k: int) -> ClassProbabilities:
    rng = np.random.default_rng(0)
    msg = ClassProbabilities(height=h, width=w, k=k, num_classes=41)
    msg.header.frame_id = "camera_color_optical_frame"
    msg.class_ids = rng.integers(0, 41, k * h * w, dtype=np.uint8)
    msg.probabilities = rng.integers(0, 65536, k * h * w, dtype=np.uint16)
    return msg


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--messages", type=int, default=300, help="ping-pong exchanges (and burst size)")
    ap.add_argument("--window", type=int, default=4, help="messages in flight in the throughput test")
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--k", type=int, default=3)
    args = ap.parse_args(argv)

    os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))  # own domain unless told
    scratch = Path(tempfile.mkdtemp(prefix="clseg-bench-transport-"))
    graph_file = scratch / "bench_graph.yaml"
    graph_file.write_text(yaml.safe_dump({"graph": {"name": "bench_transport", "nodes": [{
        "name": "bench_relay", "executable": "relay",
        "parameters": {"message_type": "clseg_msgs/msg/ClassProbabilities", "report_period": 0.0},
        "remappings": {"input": "/bench/ping", "output": "/bench/pong"}}]}}))
    log = open(scratch / "graph.log", "w")
    runner = GraphRunner(load_graph(graph_file), out=log)
    runner_thread = threading.Thread(target=runner.run, daemon=True)
    runner_thread.start()

    rclpy.init()
    node = Node("bench_transport")
    qos = QoSProfile(depth=args.window + 2, reliability=ReliabilityPolicy.RELIABLE)
    arrivals: dict[int, float] = {}
    cond = threading.Condition()

    def on_pong(msg: ClassProbabilities) -> None:  # deserialised, as a real subscriber would
        now = time.perf_counter()
        with cond:
            arrivals[int(msg.header.stamp.nanosec)] = now
            cond.notify_all()

    node.create_subscription(ClassProbabilities, "/bench/pong", on_pong, qos)
    pub = node.create_publisher(ClassProbabilities, "/bench/ping", qos)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    msg = make_message(args.height, args.width, args.k)
    size = len(serialize_message(msg))
    try:
        deadline = time.monotonic() + 60
        while pub.get_subscription_count() == 0 or node.count_publishers("/bench/pong") == 0:
            if time.monotonic() > deadline:
                print("error: the relay node did not come up; see", scratch / "graph.log", file=sys.stderr)
                return 1
            time.sleep(0.1)

        def send(i: int) -> float:
            msg.header.stamp.nanosec = i
            t = time.perf_counter()
            pub.publish(msg)
            return t

        def wait_arrival(i: int, timeout: float = 10.0) -> float:
            with cond:
                if not cond.wait_for(lambda: i in arrivals, timeout):
                    raise TimeoutError(f"message {i} did not come back within {timeout} s")
                return arrivals[i]

        for i in range(10):  # warm-up
            wait_arrival(i) if send(i) else None
        rtts = []
        for i in range(10, 10 + args.messages):
            t = send(i)
            rtts.append((wait_arrival(i) - t) * 1e3)

        base = 10 + args.messages
        t0 = time.perf_counter()
        for j in range(args.messages):
            if j >= args.window:
                wait_arrival(base + j - args.window)
            send(base + j)
        t_end = wait_arrival(base + args.messages - 1)
        rate = args.messages / (t_end - t0)

        print(f"transport benchmark: clseg_msgs/ClassProbabilities {args.width}x{args.height}, k={args.k}, "
              f"{size / 1e6:.2f} MB serialised, Fast DDS, two processes on localhost")
        print(f"  round trip (publish -> relay -> deserialised here), {len(rtts)} messages, one in flight:")
        print(f"    median {statistics.median(rtts):.2f} ms   p95 {percentile(rtts, 95):.2f} ms   "
              f"min {min(rtts):.2f} ms   max {max(rtts):.2f} ms")
        print(f"  throughput, {args.messages} messages, {args.window} in flight (each message crosses twice):")
        print(f"    {rate:.1f} round trips/s   {rate * size / 1e6:.1f} MB/s each way")
        return 0
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown()
        runner.request_stop()
        runner_thread.join(timeout=30)
        log.close()


if __name__ == "__main__":
    raise SystemExit(main())
