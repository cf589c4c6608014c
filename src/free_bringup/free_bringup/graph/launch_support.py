"""Turn a graph description (free_bringup.graph) into a launch_ros LaunchDescription.

Only used by ``launch/*.launch.py`` on machines with a full ROS 2 install (launch_ros is not
on PyPI); the process launcher (free_bringup.graph.launcher) is the other front end of the same
``NodeSpec`` lists, planned by the same function (:func:`free_bringup.graph.launcher.plan`).

    ros2 launch free_bringup sim.launch.py [config:=FILE] [out:=DIR] [paused:=true] [record:=false]

* ``out`` unset: a fresh run directory ``runs/<graph>-<time>`` (like ``./free launch``), checked
  before any node starts (:func:`free_bringup.graph.preflight.preflight`).
* A required node that exits while the launch is not shutting down ends the launch: its
  ``OnProcessExit`` handler emits ``Shutdown`` with a reason naming the node and its exit
  code and raises :class:`RequiredNodeExited`, so ``ros2 launch`` exits with code 1
  (launch 3.4 returns 0 after a plain ``Shutdown`` action, 1 when an action raises).
  Ctrl-C stops every node and ``ros2 launch`` returns 0.
"""
from __future__ import annotations


class RequiredNodeExited(RuntimeError):
    """A required node of the graph exited on its own (the launch fails)."""


def node_kwargs(spec) -> dict:
    """The ``launch_ros.actions.Node`` arguments of one :class:`NodeSpec` (pure; no launch import)."""
    return dict(package=spec.package, executable=spec.executable, name=spec.name,
                namespace=spec.namespace or None, parameters=[dict(spec.parameters)],
                remappings=[tuple(r) for r in spec.remappings], additional_env=dict(spec.env),
                output='screen')


def specs_for(graph: str, config: str = '', out: str = '', paused: str = 'false', record: str = 'true'):
    """(cfg, run_dir, specs) of a launch from its launch arguments (strings, as launch passes them)."""
    from free_bringup.graph.launcher import plan
    sets = ['paused=true'] if paused.strip().lower() in ('true', '1', 'yes') else []
    return plan(graph, config or None, sets, out or None,
                record=record.strip().lower() not in ('false', '0', 'no'))


def _on_required_exit(spec):
    def handler(event, context):
        if context.is_shutdown:          # the launch is stopping the graph (Ctrl-C, another failure)
            return None
        from launch.actions import OpaqueFunction, Shutdown
        reason = (f'required node {spec.fq_name} ({spec.package}/{spec.executable}) exited with code '
                  f'{event.returncode}')

        def fail(_context):
            raise RequiredNodeExited(reason)
        return [Shutdown(reason=reason), OpaqueFunction(function=fail)]
    return handler


def specs_to_nodes(specs):
    """launch_ros Nodes; a required node's exit ends the launch with a non-zero code.
    A composed process (``spec.nodes``) gets the launcher's params file and node-specific
    namespace remaps (it hosts several nodes, so no ``name``/``namespace``)."""
    import tempfile
    from pathlib import Path

    from launch_ros.actions import Node

    from free_bringup.graph.launcher import params_file_for

    def one(s):
        on_exit = _on_required_exit(s) if s.required else None
        if s.nodes:
            params = params_file_for(s, Path(tempfile.mkdtemp(prefix='free-launch-')))
            remaps = [a for n in s.nodes for a in ('-r', f'{n.name}:__ns:={n.namespace or "/"}')]
            return Node(package=s.package, executable=s.executable, parameters=[str(params)],
                        ros_arguments=remaps, additional_env=dict(s.env), output='screen', on_exit=on_exit)
        return Node(**node_kwargs(s), on_exit=on_exit)
    return [one(s) for s in specs]


def generate_for(graph: str):
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction
    from launch.substitutions import LaunchConfiguration

    from free_bringup.graph.preflight import preflight

    def _setup(context):
        from launch.actions import SetEnvironmentVariable

        from free_common import dds
        # the nodes' environment: the bench's DDS profile, unless the user named one
        env = [SetEnvironmentVariable(k, v) for k, v in dds.apply(dict(context.environment)).items()
               if k in dds.ENV_VARS and k not in context.environment]
        args = {k: LaunchConfiguration(k).perform(context) for k in ('config', 'out', 'paused', 'record')}
        cfg, run_dir, specs = specs_for(graph, **args)
        preflight(run_dir, cfg)
        return env + [LogInfo(msg=f'{graph} graph: {len(specs)} nodes, run directory {run_dir}')] + \
            specs_to_nodes(specs)

    return LaunchDescription([
        DeclareLaunchArgument('config', default_value='', description=f'{graph} graph YAML or shipped config name'),
        DeclareLaunchArgument('out', default_value='', description='run directory (default: runs/<graph>-<time>)'),
        DeclareLaunchArgument('paused', default_value='false',
                              description='sim: wait for sim/run (std_msgs/Bool, transient local) to start'),
        DeclareLaunchArgument('record', default_value='true', description='start the recorder'),
        OpaqueFunction(function=_setup),
    ])
