"""ament_python package of clseg: nodes (clseg_nodes), ROS-free core (clseg_core), tools (clseg_tools)."""
from setuptools import find_packages, setup

PACKAGE = "clseg_nodes"

# One console entry point per node; `./clseg launch` starts them as `<package>/<executable>`.
NODES = {
    "relay": "clseg_nodes.relay_node:main",
    "player": "clseg_nodes.player_node:main",
    "recorder": "clseg_nodes.recorder_node:main",
    "pose_intake": "clseg_nodes.pose_intake_node:main",
    "segmentation": "clseg_nodes.segmentation_node:main",
    "mapper": "clseg_nodes.mapper_node:main",
    "pseudo_labels": "clseg_nodes.pseudo_label_node:main",
    "trainer": "clseg_nodes.trainer_node:main",
    "bandwidth": "clseg_nodes.bandwidth_node:main",
    "foxglove_bridge": "clseg_nodes.foxglove_node:main",
}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="clseg developers",
    description="On-robot continual adaptation of semantic segmentation (ROS 2 Jazzy).",
    license="Apache-2.0",
    entry_points={"console_scripts": [f"{name} = {target}" for name, target in NODES.items()]},
)
