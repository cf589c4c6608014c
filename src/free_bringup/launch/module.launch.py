"""launch_ros front end of the 'module' graph (same description as `./free launch module`).

    ros2 launch free_bringup module.launch.py [config:=/path/to/module.yaml] [out:=runs/x]
"""
from free_bringup.graph.launch_support import generate_for

GRAPH = 'module'


def generate_launch_description():
    return generate_for(GRAPH)
