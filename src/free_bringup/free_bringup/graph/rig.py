"""The ``rig`` and ``module`` node graphs (thesis ch. 5 apparatus), as :class:`NodeSpec` lists.

``rig`` — one FREE on channel ``channel`` (default 0):
    regulator_driver (managed node, ``autostart``) + one IMU driver in ``/free<ch>`` +
    free_control's controller in ``/free<ch>`` + the recorder (unless ``record: false``).
``module`` — four FREEs (thesis Sec. 4.8 / 5.3 module VI):
    regulator_driver for channels 0–3 + the IMU driver in ``/module`` + module_commander in
    ``/module`` + the recorder.

Configs: ``config/rig_bucknell.yaml`` (the real rig) is the default of both graphs; the
stand-ins (simulated DAQ backend, emulated IMU) are only used when asked for by name,
``--config rig_simulated`` — a default never silently fakes the hardware.

Config keys:

``rig_run``      true on real hardware: the regulator refuses the simulated DAQ backend
                 and an emulated IMU is refused here (stand-ins never fake a rig run)
``channel``      bench channel of the ``rig`` graph (0–3)
``regulator``    ROS parameters of ``regulator_driver`` (``channels`` is set by the graph;
                 ``command_source`` defaults to the graph's commander: ``/free<ch>/controller``,
                 ``/module/module_commander`` — the driver follows no other publisher)
``imu``          ``driver`` (razor | bno055 | vmu931 | arduino), ``parameters`` (ROS
                 parameters of that driver), optional ``emulator`` (ROS parameters of
                 ``imu_emulator``, a pty stand-in of the device; ``port: auto`` picks a
                 unique pty symlink path per launch)
``controller``   ROS parameters of the controller (``rig``)
``module``       ROS parameters of module_commander (``module``)
``recorder``     ROS parameters of the recorder; ``record`` (default true).  Unless the
                 config gives ``topics``/``regex``, the graph records its own topics:
                 ``topics`` = what its nodes always publish (the experiment runner waits
                 for the recorder on each), ``regex`` = optional ones (operator commands,
                 an elongation tracker) recorded when they appear
``use_sim_time`` default false (the rig runs on wall time)

No rclpy here.
"""
from __future__ import annotations

import os
import re
import tempfile
import uuid

from free_bringup.graph import camera as camera_mod
from free_bringup.graph.spec import NodeSpec, merged, recorder_spec
from free_common.contract import DEFAULT_IMU_RATE, channel_namespace, sensor_timeout_for

IMU_DRIVERS = {'razor': 'razor_imu', 'bno055': 'bno055_imu', 'vmu931': 'vmu931_imu',
               'arduino': 'arduino_bridge'}
MODULE_NAMESPACE = '/module'


def _common(cfg: dict) -> dict:
    return {'use_sim_time': bool(cfg.get('use_sim_time', False))}


def _regulator(cfg: dict, channels, command_source: str) -> NodeSpec:
    """The regulator driver for ``channels``, following the commands of ``command_source``
    (the graph's commander, fully qualified) only, unless the config names another."""
    params = merged({'rig_run': bool(cfg.get('rig_run', False)), 'command_source': command_source},
                    cfg.get('regulator'))
    params['channels'] = [int(c) for c in channels]
    params['autostart'] = True          # no lifecycle manager in the launcher
    params['rig_run'] = bool(cfg.get('rig_run', False))
    return NodeSpec('free_drivers', 'regulator_driver', 'regulator', '', params)


def _auto_port() -> str:
    d = os.path.join(tempfile.gettempdir(), f'free_bench-{os.getuid()}')
    return os.path.join(d, f'ttyIMU-{os.getpid()}-{uuid.uuid4().hex[:8]}')


def imu_rate(cfg: dict) -> float:
    """Publish rate of the graph's IMU, Hz: its driver's ``rate`` / ``max_rate``, else the
    emulator's ``rate``, else :data:`~free_common.contract.DEFAULT_IMU_RATE`."""
    imu = dict(cfg.get('imu') or {})
    params = dict(imu.get('parameters') or {})
    emu = imu.get('emulator') if isinstance(imu.get('emulator'), dict) else {}
    for v in (params.get('rate'), params.get('max_rate'), emu.get('rate')):
        if isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0:
            return float(v)
    return DEFAULT_IMU_RATE


def _imu(cfg: dict, namespace: str) -> list:
    imu = dict(cfg.get('imu') or {})
    kind = imu.get('driver', 'bno055')
    if kind not in IMU_DRIVERS:
        raise ValueError(f'imu.driver must be one of {sorted(IMU_DRIVERS)}, got {kind!r}')
    params = merged({}, imu.get('parameters'))
    emu = imu.get('emulator')
    specs = []
    if emu:
        if cfg.get('rig_run'):
            raise ValueError('rig_run is true but imu.emulator is set: an emulated IMU is a '
                             'stand-in and cannot be part of a rig run')
        if params.get('port', 'auto') == 'auto':
            params['port'] = _auto_port()
        eparams = merged({'device': kind}, emu if isinstance(emu, dict) else {})
        eparams['link_path'] = params['port']
        eparams['device'] = kind
        specs.append(NodeSpec('free_sim', 'imu_emulator', 'imu_emulator', namespace, eparams))
    elif params.get('port') == 'auto':
        raise ValueError("imu.parameters.port 'auto' only makes sense with imu.emulator")
    params.setdefault('use_sim_time', _common(cfg)['use_sim_time'])
    specs.append(NodeSpec('free_drivers', IMU_DRIVERS[kind], IMU_DRIVERS[kind], namespace, params))
    return specs


# Recorded by default.  RIG_TOPICS: published by the rig graph's own nodes; RIG_OPTIONAL: by
# an operator / experiment script or extra hardware (an elongation tracker), when present.
RIG_TOPICS = ['pressure_cmd', 'pressure', 'imu/data', 'rotation', 'reference', 'controller/state']
RIG_OPTIONAL = ['rotation_setpoint', 'rotation_trajectory', 'extension']
MODULE_TOPICS = ['imu/data', 'orientation', 'state']
MODULE_OPTIONAL = ['motion', 'pressures']
DIAGNOSTICS = '/diagnostics'


def _optional_regex(names) -> str:
    return '^(' + '|'.join(re.escape(n) for n in names) + ')$'


def _recorder(cfg: dict, topics: list, optional: list) -> list:
    if not cfg.get('record', True):
        return []
    params = merged(_common(cfg), cfg.get('recorder'))
    if 'topics' not in params and 'regex' not in params:
        params['topics'] = list(topics)
        params['regex'] = _optional_regex(optional)
    return [recorder_spec(params)]


def rig_graph(cfg: dict) -> list[NodeSpec]:
    """Regulator driver + IMU driver (+ emulator) + controller (+ recorder) for one FREE."""
    ch = int(cfg.get('channel', 0))
    if not 0 <= ch <= 3:
        raise ValueError(f'channel must be 0..3, got {ch}')
    ns = channel_namespace(ch)
    specs = [_regulator(cfg, [ch], f'{ns}/controller')]
    specs += _imu(cfg, ns)
    # the rig runs on wall time: the controller computes on its own timer at ``rate``
    # sensor_timeout (unless the config sets it): 25 periods of the IMU (sensor_timeout_for)
    ctl = merged({'trigger': 'timer', 'sensor_timeout': sensor_timeout_for(imu_rate(cfg))},
                 merged(_common(cfg), cfg.get('controller')))
    specs.append(NodeSpec('free_control', 'controller', 'controller', ns, ctl))
    topics = list(RIG_TOPICS)
    if camera_mod.enabled(cfg):   # camera (device) → camera_tracker → rotation_fusion → controller
        specs[-1].remappings.append(camera_mod.FUSED_REMAP)
        specs += camera_mod.camera_chain(cfg, ns, simulated=False, use_sim_time=_common(cfg)['use_sim_time'])
        topics += camera_mod.CAMERA_TOPICS
    specs += _recorder(cfg, [f'{ns}/{t}' for t in topics] + [DIAGNOSTICS],
                       [f'{ns}/{t}' for t in RIG_OPTIONAL])
    return specs


def module_graph(cfg: dict) -> list[NodeSpec]:
    """Regulator driver (4 channels) + IMU driver + module commander (+ recorder)."""
    mod = merged({}, cfg.get('module'))
    chans = [int(c) for c in mod.get('free_channels', [0, 1, 2, 3])]
    if len(chans) != 4 or len(set(chans)) != 4 or not all(0 <= c <= 3 for c in chans):
        raise ValueError(f'module.free_channels must be 4 distinct channels 0..3, got {chans}')
    specs = [_regulator(cfg, sorted(chans), f'{MODULE_NAMESPACE}/module_commander')]
    specs += _imu(cfg, MODULE_NAMESPACE)
    mod.setdefault('use_sim_time', _common(cfg)['use_sim_time'])
    mod['free_channels'] = chans
    specs.append(NodeSpec('free_drivers', 'module_commander', 'module_commander', MODULE_NAMESPACE, mod))
    per_channel = [f'{channel_namespace(c)}/{t}' for c in sorted(chans) for t in ('pressure_cmd', 'pressure')]
    specs += _recorder(cfg, per_channel + [f'{MODULE_NAMESPACE}/{t}' for t in MODULE_TOPICS] + [DIAGNOSTICS],
                       [f'{MODULE_NAMESPACE}/{t}' for t in MODULE_OPTIONAL])
    return specs

