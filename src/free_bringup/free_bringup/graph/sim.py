"""The simulated graphs: simulator + controller (``sim``) and its open-loop variant (no
controller; a timed pressure program), each with the recorder.  No rclpy import."""
from __future__ import annotations

import sys

from free_bringup.graph import camera as camera_mod
from free_bringup.graph.spec import NodeSpec, merged, recorder_spec
from free_common.contract import channel_namespace, sensor_timeout_for

SIM_TOPICS = ['pressure_cmd', 'pressure', 'imu/data', 'rotation', 'reference', 'sim/state', 'extension',
              'controller/state', 'rotation_setpoint', 'rotation_trajectory']
# What the composed lockstep process (free_bringup lockstep_composed) writes into the bag
# itself; the recorder it hosts takes the rest of SIM_TOPICS from DDS.
COMPOSED_TOPICS = ['pressure_cmd', 'pressure', 'imu/data', 'rotation', 'reference', 'sim/state', 'extension',
                   'controller/state']
SIM_SWEEP_TOPICS = ['pressure_cmd', 'pressure', 'imu/data', 'sim/state', 'extension', 'pressure_schedule']


def _simulated(cfg: dict, commander: str, topics: list) -> list[NodeSpec]:
    """Simulator + one free_control node ``commander`` (parameters in ``cfg[commander]``)
    + recorder of ``topics`` (unless ``record`` is false), in the channel's namespace."""
    ns = channel_namespace(int(cfg.get('channel', 0)))
    lockstep = cfg.get('clock_mode', 'lockstep') == 'lockstep'
    # lockstep always starts paused (its first sample must wait for the controller; the
    # experiment runner publishes sim/run); realtime runs at once unless ``paused`` is true
    sim = merged({'clock_mode': 'lockstep' if lockstep else 'realtime',
                  'start_paused': lockstep or bool(cfg.get('paused', False))}, cfg.get('simulator'))
    # the IMU rate: one sample per step in lockstep, imu_rate in realtime (node defaults 500 / 100 Hz)
    imu_rate = sim.get('step_rate', 500.0) if lockstep else sim.get('imu_rate', 100.0)
    cmd = merged({'use_sim_time': lockstep, 'trigger': 'sample' if lockstep else 'timer'},
                 cfg.get(commander))
    if commander == 'controller':
        cmd.setdefault('sensor_timeout', sensor_timeout_for(imu_rate))
    specs = [NodeSpec('free_sim', 'simulator', 'simulator', ns, sim),
             NodeSpec('free_control', commander, commander, ns, cmd)]
    composed = bool(cfg.get('composed', False)) and lockstep and commander == 'controller'
    if camera_mod.enabled(cfg):
        # camera: true — camera_sim (stand-in) → camera_tracker → rotation_fusion; the
        # controller closes the loop on imu/fused.  The composed process hosts only the
        # simulator, controller and recorder: the camera chain needs the distributed graph.
        if composed:
            print('camera: true: the composed lockstep process has no camera chain; running the '
                  'distributed lockstep graph (separate processes over DDS) instead', file=sys.stderr, flush=True)
            composed = False
        if commander == 'controller':
            specs[1].remappings.append(camera_mod.FUSED_REMAP)
        # open loop in lockstep: the camera is the measurement; every due frame is rendered
        specs += camera_mod.camera_chain(cfg, ns, simulated=True, use_sim_time=lockstep,
                                         every_frame=lockstep and commander == 'pressure_schedule')
        topics = list(topics) + [t for t in camera_mod.CAMERA_TOPICS if t not in topics]
    if composed:
        topics = [t for t in topics if t not in COMPOSED_TOPICS]
    if cfg.get('record', True):
        specs.append(recorder_spec(merged({'use_sim_time': lockstep, 'topics': [f'{ns}/{t}' for t in topics]},
                                          cfg.get('recorder'))))
    if composed:   # one process: simulator + controller (+ recorder), stepped without DDS
        env = {'FREE_COMPOSED_RECORDER': '1'} if cfg.get('record', True) else {}
        return [NodeSpec('free_bringup', 'lockstep_composed', 'lockstep_composed', ns, nodes=specs, env=env)]
    return specs


def sim_graph(cfg: dict) -> list[NodeSpec]:
    """Simulator + controller (+ recorder unless ``record`` is false) for one channel.

    ``cfg`` keys: ``channel``, ``clock_mode`` ('lockstep' | 'realtime'), ``paused``
    (realtime: wait for ``sim/run``; lockstep always does), ``record``, ``composed`` (lockstep
    only: the three nodes in one process, ``nodes.lockstep_composed``), and per-node
    parameter dicts ``simulator``, ``controller``, ``recorder``.  The controller's
    ``sensor_timeout`` defaults to 25 IMU periods (:func:`free_common.contract.sensor_timeout_for`).
    In lockstep the simulator owns ``/clock``, every other node uses sim time and the
    controller computes once per sample.
    """
    return _simulated(cfg, 'controller', SIM_TOPICS)


def sim_sweep_graph(cfg: dict) -> list[NodeSpec]:
    """Open-loop variant of :func:`sim_graph`: simulator + ``pressure_schedule`` (+ recorder).

    No controller: free_control's ``pressure_schedule`` node commands the levels of a
    timed pressure program (static sweep, thesis Sec. 6.1) — in lockstep once per sample
    with the sample's stamp, in realtime at its ``rate``.  ``cfg['pressure_schedule']``
    holds its parameters; a ``controller`` section is ignored.
    """
    return _simulated(cfg, 'pressure_schedule', SIM_SWEEP_TOPICS)
