"""ament_python packaging of codesign_ros (README, "As a ROS 2 package")."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "codesign_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "bench", "bench.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/msg_schemas", glob("msg_schemas/*.json")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    package_data={PACKAGE: ["data/*.yaml", "data/*.xml"]},
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="codesign_ros developers",
    maintainer_email="codesign-ros@example.org",
    description="GNN-driven co-design of soft voxel robots in EvoGym, with ROS 2 nodes.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "codesign = codesign_ros.cli:main",
            "evolution_manager = codesign_ros.nodes.evolution_manager:main",
            "trainer_worker = codesign_ros.nodes.trainer_worker:main",
            "simulator_bridge = codesign_ros.nodes.simulator_bridge:main",
            "replay = codesign_ros.nodes.replay:main",
        ],
    },
)
