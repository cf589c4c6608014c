"""Node-graph descriptions: one description, two front ends.

A graph is a list of :class:`NodeSpec`.  ``free_bringup.launcher`` starts each spec as its
own process (finding the executable through the ament index like ``ros2 run``); the
``launch/*.launch.py`` files turn the same specs into ``launch_ros`` ``Node`` actions for
labs with a full ROS 2 install.  No rclpy import here.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Callable

from free_common.contract import channel_namespace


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

    @property
    def fq_name(self) -> str:
        ns = self.namespace.rstrip('/')
        return f'{ns}/{self.name}' if ns else f'/{self.name}'


def _ns(channel: int) -> str:
    return channel_namespace(channel)


def _merged(base: dict, override: dict | None) -> dict:
    out = copy.deepcopy(base)
    for k, v in (override or {}).items():
        out[k] = v
    return out


SIM_TOPICS = ['pressure_cmd', 'pressure', 'imu/data', 'rotation', 'reference', 'sim/state', 'extension',
              'controller/state', 'rotation_setpoint', 'rotation_trajectory']


def sim_graph(cfg: dict) -> list[NodeSpec]:
    """Simulator + controller (+ recorder unless ``record`` is false) for one channel.

    ``cfg`` keys: ``channel``, ``clock_mode`` ('lockstep' | 'realtime'), ``record``,
    and per-node parameter dicts ``simulator``, ``controller``, ``recorder``.
    In lockstep the simulator owns ``/clock``, every other node uses sim time and the
    controller computes once per sample.
    """
    ch = int(cfg.get('channel', 0))
    ns = _ns(ch)
    lockstep = cfg.get('clock_mode', 'lockstep') == 'lockstep'
    sim = _merged({'clock_mode': 'lockstep' if lockstep else 'realtime',
                   'start_paused': lockstep}, cfg.get('simulator'))
    ctl = _merged({'use_sim_time': lockstep, 'trigger': 'sample' if lockstep else 'timer'},
                  cfg.get('controller'))
    specs = [NodeSpec('free_sim', 'simulator', 'simulator', ns, sim),
             NodeSpec('free_control', 'controller', 'controller', ns, ctl)]
    if cfg.get('record', True):
        rec = _merged({'use_sim_time': lockstep, 'topics': [f'{ns}/{t}' for t in SIM_TOPICS]},
                      cfg.get('recorder'))
        specs.append(NodeSpec('free_bringup', 'recorder', 'recorder', '', rec))
    return specs


SIM_SWEEP_TOPICS = ['pressure_cmd', 'pressure', 'imu/data', 'sim/state', 'extension', 'pressure_schedule']


def sim_sweep_graph(cfg: dict) -> list[NodeSpec]:
    """Open-loop variant of :func:`sim_graph`: simulator + ``pressure_schedule`` (+ recorder).

    No controller: free_control's ``pressure_schedule`` node commands the levels of a
    timed pressure program (static sweep, thesis Sec. 6.1) — in lockstep once per sample
    with the sample's stamp, in realtime at its ``rate``.  ``cfg['pressure_schedule']``
    holds its parameters; a ``controller`` section is ignored.
    """
    ch = int(cfg.get('channel', 0))
    ns = _ns(ch)
    lockstep = cfg.get('clock_mode', 'lockstep') == 'lockstep'
    sim = _merged({'clock_mode': 'lockstep' if lockstep else 'realtime',
                   'start_paused': lockstep}, cfg.get('simulator'))
    cmd = _merged({'use_sim_time': lockstep, 'trigger': 'sample' if lockstep else 'timer'},
                  cfg.get('pressure_schedule'))
    specs = [NodeSpec('free_sim', 'simulator', 'simulator', ns, sim),
             NodeSpec('free_control', 'pressure_schedule', 'pressure_schedule', ns, cmd)]
    if cfg.get('record', True):
        rec = _merged({'use_sim_time': lockstep, 'topics': [f'{ns}/{t}' for t in SIM_SWEEP_TOPICS]},
                      cfg.get('recorder'))
        specs.append(NodeSpec('free_bringup', 'recorder', 'recorder', '', rec))
    return specs


GRAPHS: dict[str, Callable[[dict], list[NodeSpec]]] = {'sim': sim_graph}
# Open-loop variants (no controller) of the graphs above, used by open-loop experiments
# (kind 'sweep'); keyed like GRAPHS.  A rig variant needs graphs_rig support (not yet).
OPEN_LOOP_GRAPHS: dict[str, Callable[[dict], list[NodeSpec]]] = {'sim': sim_sweep_graph}

try:  # rig / module graphs are contributed by free_bringup.graphs_rig
    from free_bringup.graphs_rig import RIG_GRAPHS as _RIG_GRAPHS
    GRAPHS.update(_RIG_GRAPHS)
except ImportError:  # pragma: no cover - only while that module does not exist yet
    pass
