"""Turn a graph description (free_bringup.graph) into a launch_ros LaunchDescription.

Only used by ``launch/*.launch.py`` on machines with a full ROS 2 install (launch_ros is not
on PyPI); the process launcher (free_bringup.graph.launcher) is the other front end of the same
``NodeSpec`` lists.
"""
import os


def specs_to_nodes(specs):
    """launch_ros Nodes; a required node's exit shuts the launch down (launcher policy).
    A composed process (``spec.nodes``) gets the launcher's params file and node-specific
    namespace remaps (it hosts several nodes, so no ``name``/``namespace``)."""
    import tempfile
    from pathlib import Path

    from launch.actions import Shutdown
    from launch_ros.actions import Node

    from free_bringup.graph.launcher import params_file_for

    def one(s):
        on_exit = [Shutdown(reason=f'required node {s.fq_name} exited')] if s.required else None
        if s.nodes:
            params = params_file_for(s, Path(tempfile.mkdtemp(prefix='free-launch-')))
            remaps = [a for n in s.nodes for a in ('-r', f'{n.name}:__ns:={n.namespace or "/"}')]
            return Node(package=s.package, executable=s.executable, parameters=[str(params)],
                        ros_arguments=remaps, additional_env=dict(s.env), output='screen', on_exit=on_exit)
        return Node(package=s.package, executable=s.executable, name=s.name,
                    namespace=s.namespace or None, parameters=[s.parameters],
                    remappings=list(s.remappings), additional_env=dict(s.env), output='screen',
                    on_exit=on_exit)
    return [one(s) for s in specs]


def generate_for(graph: str):
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction
    from launch.substitutions import LaunchConfiguration

    from free_bringup.graph.launcher import load_config
    from free_bringup.graph.registry import GRAPHS

    def _setup(context):
        cfg_path = LaunchConfiguration('config').perform(context) or None
        out = LaunchConfiguration('out').perform(context)
        cfg = load_config(cfg_path, graph)
        if cfg.get('record', True):
            cfg.setdefault('recorder', {}).setdefault('bag_path', os.path.abspath(os.path.join(out, 'bag')))
        return specs_to_nodes(GRAPHS[graph](cfg))

    return LaunchDescription([
        DeclareLaunchArgument('config', default_value='', description=f'{graph} graph YAML'),
        DeclareLaunchArgument('out', default_value='runs/launch', description='run directory'),
        OpaqueFunction(function=_setup),
    ])
