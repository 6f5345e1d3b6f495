"""`./clseg demo`: the main job on the embedded default.

It runs what the graph can do today and says plainly what it cannot do yet: the segmentation,
mapping and training stages are tracked as open issues and are not implemented in this version.
"""
from __future__ import annotations

import sys

from clseg_tools import bench_transport

STAGES = [
    ("interfaces (clseg_msgs)", True),
    ("graph launcher (./clseg launch)", True),
    ("bag player / recorder, converters, synthetic scenes", False),
    ("segmentation node (Fast-SCNN)", False),
    ("pose intake, semantic mapper, pseudo labels", False),
    ("replay trainer (closing the loop)", False),
]


def demo(argv: list[str]) -> int:
    print("clseg demo")
    for name, done in STAGES:
        print(f"  [{'x' if done else ' '}] {name}")
    print("The adaptation loop is not implemented yet, so this demo cannot show adaptation. It runs the\n"
          "part that exists: two processes exchanging 640x480 class-probability messages over DDS.\n")
    return bench_transport.main(argv or ["--messages", "200"])


if __name__ == "__main__":
    sys.exit(demo(sys.argv[1:]))
