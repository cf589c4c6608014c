"""Node-graph descriptions: one description, two front ends.

A graph is a list of :class:`NodeSpec`.  ``free_bringup.graph.launcher`` starts each spec
as its own process (finding the executable through the ament index like ``ros2 run``);
the ``launch/*.launch.py`` files turn the same specs into ``launch_ros`` ``Node`` actions
(``free_bringup.graph.launch_support``) for labs with a full ROS 2 install.  This module
holds the spec and the builders the graphs share; the graphs themselves are in
``graph.sim`` and ``graph.rig``, indexed by name in ``graph.registry``.  No rclpy import.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field


@dataclass
class NodeSpec:
    package: str
    executable: str
    name: str
    namespace: str = ''
    parameters: dict = field(default_factory=dict)      # ROS parameters (plain values)
    remappings: list = field(default_factory=list)      # [(from, to), ...]
    required: bool = True        # the run fails (and stops) if this process dies
    # Managed (lifecycle) nodes configure + activate themselves when 'autostart' is true.
    env: dict = field(default_factory=dict)
    # Composition: the nodes this process hosts (one executable, several nodes, e.g. the
    # composed lockstep process); each keeps its own name, namespace and parameters.
    # Empty: the process is the one node described by the fields above.
    nodes: list = field(default_factory=list)

    @property
    def fq_name(self) -> str:
        ns = self.namespace.rstrip('/')
        return f'{ns}/{self.name}' if ns else f'/{self.name}'


def hosted(specs: list[NodeSpec]) -> list[NodeSpec]:
    """Every node of ``specs``, the nodes hosted by a composed process in its place."""
    return [n for s in specs for n in (s.nodes or [s])]


def merged(base: dict, override: dict | None) -> dict:
    """A deep copy of ``base`` with the keys of ``override`` (a config section) replacing its own."""
    out = copy.deepcopy(base)
    for k, v in (override or {}).items():
        out[k] = v
    return out


def recorder_spec(parameters: dict) -> NodeSpec:
    """The bench recorder (``free_recording recorder``, global namespace) with ``parameters``."""
    return NodeSpec('free_recording', 'recorder', 'recorder', '', parameters)


def console_spec(parameters: dict | None, runs_dir) -> NodeSpec:
    """The bench console (``free_console console``, ``/console``) beside a launched graph
    (``./free launch … --console``): not required — the graph runs on without it — and
    listing the runs beside this run's directory unless ``runs_dir`` is set."""
    return NodeSpec('free_console', 'console', 'console', '', merged({'runs_dir': str(runs_dir)}, parameters),
                    required=False)
