"""launch_ros front end of the 'sim' graph (same description as `./free launch sim`).

    ros2 launch free_bringup sim.launch.py [config:=/path/to/sim.yaml] [out:=runs/x]
"""
from free_bringup.graph.launch_support import generate_for

GRAPH = 'sim'


def generate_launch_description():
    return generate_for(GRAPH)
