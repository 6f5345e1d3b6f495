"""Spin an rclpy node in a background thread (benchmarks publish and wait from the main thread)."""
from __future__ import annotations

import threading

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node


class BackgroundSpinner:
    def __init__(self, node: Node) -> None:
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(node)
        self._running = True
        self._thread = threading.Thread(target=self._spin)
        self._thread.start()

    def _spin(self) -> None:
        while self._running:
            self.executor.spin_once(timeout_sec=0.05)

    def stop(self) -> None:
        self._running = False
        self._thread.join()
        self.executor.shutdown()
