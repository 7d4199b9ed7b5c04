"""par4: ament_python package; `ros2 run par4 <exe>` after a colcon build, `par4 ...` in the venv."""

from glob import glob

from setuptools import find_packages, setup

from par4_msgs_py.wiring import EXECUTABLES  # plain data: the one list of executables

package_name = "par4"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(include=["par4_control*", "par4_sim*", "par4_can*", "par4_msgs_py*", "par4_tools*"]),
    package_data={"par4_msgs_py": ["fastdds_profile.xml", "fastdds_localhost.xml", "fastdds_shm.xml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/config/scenarios", glob("config/scenarios/*.yaml")),
        ("share/" + package_name + "/config/tuned", glob("config/tuned/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,  # par4_msgs_py/fastdds_*.xml are handed to Fast DDS by their paths
    maintainer="par4 developers",
    maintainer_email="par4@example.com",
    description="SPD-TDE control of a 4-DOF parallel robot, with simulator, recorder and reports",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [f"{exe} = {target}" for exe, target in EXECUTABLES.items()]
        + ["par4 = par4_tools.cli:main", "compose = par4_tools.compose:main"],  # `ros2 run par4 compose a,b`
    },
)
