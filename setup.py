"""ament_python package definition of chair_perception."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "chair_perception"

NODES = (
    "camera_sim",
    "voxel_preprocessor",
    "part_filter",
    "structure_verifier",
    "bag_player",
    "recorder",
)

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")
         + ["config/chair_perception.rviz", "config/foxglove_layout.json"]),
        (f"share/{PACKAGE}/config/models", glob("config/models/*.json")),
    ],
    package_data={PACKAGE: ["py.typed"]},
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="chair_perception maintainers",
    maintainer_email="maintainers@chair-perception.dev",
    description="Chair detection with a noisy time-of-flight camera on a moving robot.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            f"{name} = {PACKAGE}.nodes.{name}:main" for name in NODES
        ]
        + [f"chair-perception = {PACKAGE}.tools.cli:main"],
    },
)
