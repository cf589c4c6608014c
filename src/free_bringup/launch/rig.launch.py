"""launch_ros front end of the 'rig' graph (same description as `./free launch rig`).

    ros2 launch free_bringup rig.launch.py [config:=/path/to/rig.yaml] [out:=runs/x]
"""
from free_bringup.graph.launch_support import generate_for

GRAPH = 'rig'


def generate_launch_description():
    return generate_for(GRAPH)
