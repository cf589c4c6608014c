"""launch_ros front end of the 'sim' graph (same description as `./free launch sim`).

    ros2 launch free_bringup sim.launch.py [config:=FILE|NAME] [out:=DIR] [paused:=true] [record:=false]

Default run directory: a fresh runs/sim-<time>.  Exit code 1 when a required node exits on its
own (free_bringup.graph.launch_support), 0 after Ctrl-C.
"""
from free_bringup.graph.launch_support import generate_for

GRAPH = 'sim'


def generate_launch_description():
    return generate_for(GRAPH)
