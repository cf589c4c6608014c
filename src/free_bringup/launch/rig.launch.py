"""launch_ros front end of the 'rig' graph (same description as `./free launch rig`).

    ros2 launch free_bringup rig.launch.py [config:=FILE|NAME] [out:=DIR] [paused:=true] [record:=false]

Default run directory: a fresh runs/rig-<time>.  Exit code 1 when a required node exits on its
own (free_bringup.graph.launch_support), 0 after Ctrl-C.
"""
from free_bringup.graph.launch_support import generate_for

GRAPH = 'rig'


def generate_launch_description():
    return generate_for(GRAPH)
