"""Write bench-topic bags from arrays (synthetic data for tests, benchmarks and tools).

No rclpy.  Messages are serialised with free_common.cdr's encoders (a few µs per message,
checked against ``rosbags``' typestore and rclpy in the tests) and written
with ``rosbags.rosbag2.Writer`` (MCAP by default, sqlite3 on request), exactly like the
recorder: log time = ``header.stamp`` for stamped types, run metadata as JSON under
``custom_data['free_bench']``.

    from free_analysis.bag.synth import BagBuilder, encode_fluid_pressure
    with BagBuilder(path, storage='mcap', metadata={'experiment': 'x', 'channel': 0}) as b:
        b.add('/free0/pressure', 'sensor_msgs/msg/FluidPressure', t_ns,
              encode_fluid_pressure(t_ns, 1234.0))

``write_series_bag`` interleaves whole time series (arrays) in time order.
"""
from __future__ import annotations

import heapq
import math
import struct
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from free_analysis.bag.writer import BagWriter
from free_common import cdr
from free_common.units import PSI

FLUID_PRESSURE = 'sensor_msgs/msg/FluidPressure'
JOINT_STATE = 'sensor_msgs/msg/JointState'
IMU = 'sensor_msgs/msg/Imu'
FLOAT64 = 'std_msgs/msg/Float64'
CLOCK = 'rosgraph_msgs/msg/Clock'

# The encoders are free_common.cdr's (the simulator's and controller's hot-path CDR),
# wrapped with the nanosecond-stamp signatures the tools use.


def _sec_nsec(stamp_ns: int):
    return divmod(int(stamp_ns), 1_000_000_000)


def encode_fluid_pressure(stamp_ns: int, pressure: float, variance: float = 0.0, frame_id: str = '') -> bytes:
    return cdr.encode_fluid_pressure(*_sec_nsec(stamp_ns), frame_id.encode(), float(pressure), float(variance))


def encode_joint_state(stamp_ns: int, names: Sequence[str], position=(), velocity=(), effort=(),
                       frame_id: str = '') -> bytes:
    return cdr.JointStateEncoder(frame_id.encode(), names).encode(
        *_sec_nsec(stamp_ns), [float(x) for x in position], [float(x) for x in velocity],
        [float(x) for x in effort])


def _cov(v) -> list:
    if v is None:
        return [0.0] * 9
    v = [float(x) for x in v]
    if len(v) == 3:
        return [v[0], 0, 0, 0, v[1], 0, 0, 0, v[2]]
    if len(v) != 9:
        raise ValueError('covariance needs 3 (diagonal) or 9 values')
    return v


def encode_imu(stamp_ns: int, orientation=(1.0, 0.0, 0.0, 0.0), angular_velocity=(0.0, 0.0, 0.0),
               linear_acceleration=(0.0, 0.0, 0.0), orientation_covariance=None,
               angular_velocity_covariance=None, linear_acceleration_covariance=None,
               frame_id: str = '') -> bytes:
    """sensor_msgs/Imu; ``orientation`` is (w, x, y, z) (the bench convention), stored x, y, z, w."""
    qw, qx, qy, qz = (float(x) for x in orientation)
    return cdr.encode_imu(*_sec_nsec(stamp_ns), frame_id.encode(), (qx, qy, qz, qw),
                          _cov(orientation_covariance), [float(x) for x in angular_velocity],
                          _cov(angular_velocity_covariance), [float(x) for x in linear_acceleration],
                          _cov(linear_acceleration_covariance))


def encode_float64(value: float) -> bytes:
    return cdr.ENCAPSULATION + struct.pack('<d', float(value))


def encode_clock(stamp_ns: int) -> bytes:
    return cdr.encode_clock(*_sec_nsec(stamp_ns))


def imu_about_z(stamp_ns: int, phi: float, phi_dot: float = 0.0, frame_id: str = 'free_cap_imu',
                accel=(0.0, 0.0, 9.81)) -> bytes:
    """Imu with the bench convention: q = (cos φ/2, 0, 0, sin φ/2), angular_velocity.z = φ̇."""
    return encode_imu(stamp_ns, (math.cos(phi / 2), 0.0, 0.0, math.sin(phi / 2)), (0.0, 0.0, phi_dot),
                      accel, (1e-6, 1e-6, 1e-6), (1e-6, 1e-6, 1e-6), (1e-3, 1e-3, 1e-3), frame_id)


class BagBuilder(BagWriter):
    """Incremental bag writer (context manager); ``add`` in non-decreasing time order."""


def merge_streams(streams: Iterable[Iterable[tuple]]):
    """Merge iterables of (t_ns, topic, msgtype, data) into one time-ordered stream (stable)."""
    return heapq.merge(*streams, key=lambda x: x[0])


def write_messages(path, messages: Iterable[tuple], storage: str = 'mcap', metadata: Mapping | None = None,
                   **kw) -> Path:
    """Write (t_ns, topic, msgtype, data) tuples (time-ordered) to a new bag at ``path``."""
    with BagBuilder(path, storage=storage, metadata=metadata, **kw) as b:
        for t_ns, topic, msgtype, data in messages:
            b.add(topic, msgtype, t_ns, data)
    return Path(path)


def _ns(t) -> np.ndarray:
    return np.round(np.asarray(t, dtype=float) * 1e9).astype(np.int64)


def series_messages(namespace: str = '/free0', **series):
    """Build per-topic message streams from arrays (times in s).  Keyword arguments:

    pressure_cmd=(t, p)  pressure=(t, p)  rotation=(t, phi[, phi_dot])  reference=(t, phi_d[, rate])
    imu=(t, phi[, phi_dot])  sim_state=(t, s, phi[, s_dot, phi_dot])  extension=(t, s[, s_dot])
    controller_state=(t, {name: values})  setpoints=(t, values)  clock=t
    Returns a list of iterables of (t_ns, topic, msgtype, data) ready for ``merge_streams``.
    """
    ns = namespace.rstrip('/')
    out = []

    def stream(topic, msgtype, t, enc):
        tn = _ns(t)
        return ((int(k), topic, msgtype, enc(i, int(k))) for i, k in enumerate(tn))

    for key, arrays in series.items():
        if arrays is None:
            continue
        if key in ('pressure_cmd', 'pressure'):
            t, p = arrays
            frame = '' if key == 'pressure_cmd' else 'regulator'
            out.append(stream(f'{ns}/{key}', FLUID_PRESSURE, t,
                              lambda i, k, p=p, f=frame: encode_fluid_pressure(k, p[i], 0.0, f)))
        elif key in ('rotation', 'reference'):
            t, phi, *rest = arrays
            rate = rest[0] if rest else np.zeros(len(t))
            out.append(stream(f'{ns}/{key}', JOINT_STATE, t,
                              lambda i, k, a=phi, r=rate: encode_joint_state(k, ['rotation'], [a[i]], [r[i]])))
        elif key == 'imu':
            t, phi, *rest = arrays
            rate = rest[0] if rest else np.zeros(len(t))
            out.append(stream(f'{ns}/imu/data', IMU, t, lambda i, k, a=phi, r=rate: imu_about_z(k, a[i], r[i])))
        elif key == 'sim_state':
            t, s, phi, *rest = arrays
            sd, pd = rest if rest else (np.zeros(len(t)), np.zeros(len(t)))
            out.append(stream(f'{ns}/sim/state', JOINT_STATE, t, lambda i, k, s=s, a=phi, sd=sd, pd=pd:
                              encode_joint_state(k, ['extension', 'rotation'], [s[i], a[i]], [sd[i], pd[i]])))
        elif key == 'extension':
            t, s, *rest = arrays
            sd = rest[0] if rest else np.zeros(len(t))
            out.append(stream(f'{ns}/extension', JOINT_STATE, t,
                              lambda i, k, s=s, sd=sd: encode_joint_state(k, ['extension'], [s[i]], [sd[i]])))
        elif key == 'controller_state':
            t, cols = arrays
            names = list(cols)
            out.append(stream(f'{ns}/controller/state', JOINT_STATE, t, lambda i, k, n=names, c=cols:
                              encode_joint_state(k, n, [c[x][i] for x in n])))
        elif key == 'setpoints':
            t, v = arrays
            out.append(stream(f'{ns}/rotation_setpoint', FLOAT64, t, lambda i, k, v=v: encode_float64(v[i])))
        elif key == 'clock':
            out.append(stream('/clock', CLOCK, arrays, lambda i, k: encode_clock(k)))
        else:
            raise ValueError(f'unknown series {key!r}')
    return out


def write_series_bag(path, storage: str = 'mcap', metadata: Mapping | None = None, namespace: str = '/free0',
                     **series) -> Path:
    """Write time series (see ``series_messages``) as one time-ordered bag."""
    return write_messages(path, merge_streams(series_messages(namespace, **series)), storage=storage,
                          metadata=metadata)


# ---------------------------------------------------------------------------- offline runs


def cubic_reference(phi0: float, phif: float, tf: float, t: float):
    """Corrected thesis Eq. (3.29) with zero end rates: (φ_d, φ̇_d) at t ∈ [0, tf]."""
    if t >= tf:
        return phif, 0.0
    if t <= 0:
        return phi0, 0.0
    d = phif - phi0
    x = t / tf
    return phi0 + d * (3 * x * x - 2 * x ** 3), d * (6 * x - 6 * x * x) / tf


def simulate_closed_loop(params='thesis_sec6_2_40deg', setpoints_deg=(50.0, 20.0, 80.0), hold: float = 3.0,
                         kind: str = 'steps', move_time: float = 1.5, kp: float = 10342.0, ki: float = 94803.0,
                         kd: float = 0.0, rate: float = 500.0, regulator: str = 'enfield_tr',
                         p_max: float = 10 * PSI, duration: float | None = None) -> dict:
    """Offline lockstep-like run (no ROS): free_sim model + regulator, free_control's
    ControlLoop (the controller node's runtime: same first cycle, goals and σ).

    Same sample order as the simulator node: at t_k the sensors are read, the controller
    computes pressure_cmd(t_k), then regulator and model advance one period.  Each set-point
    is a goal stamped with its start (a step, or a cubic of ``move_time``), as the
    experiment runner sends them.  Returns arrays t, p_cmd, p, phi, phi_dot, s, s_dot, ref,
    ref_rate (SI)."""
    from free_control.loop import ControlLoop
    from free_control.pid import PidGains
    from free_sim.model import FreeModel, FreeParams, load_parameter_set
    from free_sim.regulator import RegulatorModel
    fp = params if isinstance(params, FreeParams) else load_parameter_set(params)
    model = FreeModel(fp)
    reg = RegulatorModel.from_profile(regulator)
    loop = ControlLoop(PidGains(kp=kp, ki=ki, kd=kd, output_max=p_max), fp.handedness, lockstep=True)
    sp = [math.radians(x) for x in setpoints_deg]
    for i, target in enumerate(sp):
        loop.add_trajectory(int(round(i * hold * 1e9)), [(0.0 if kind == 'steps' else move_time, target)], 0)
    duration = hold * len(sp) if duration is None else duration
    dt_ns = int(round(1e9 / rate))
    dt = dt_ns * 1e-9
    n = int(round(duration * rate))
    out = {k: np.empty(n) for k in ('t', 'p_cmd', 'p', 'phi', 'phi_dot', 's', 's_dot', 'ref', 'ref_rate')}
    for k in range(n):
        s, phi, s_dot, phi_dot = (float(x) for x in model.state)
        loop.rotation_sample(k * dt_ns, phi, phi_dot)
        c = loop.cycle(k * dt_ns)   # in FAULT too: 0 Pa (a plant fault of the generated run)
        for key, v in (('t', k * dt), ('p_cmd', c.pressure), ('p', reg.pressure), ('phi', phi),
                       ('phi_dot', phi_dot), ('s', s), ('s_dot', s_dot), ('ref', c.phi_d), ('ref_rate', c.phi_d_dot)):
            out[key][k] = v
        model.step(reg.step(c.pressure, dt), dt)
    return out


def encode_trajectory(stamp_ns: int, waypoints, joint: str = 'rotation') -> bytes:
    """trajectory_msgs/JointTrajectory with (time_from_start s, position rad) waypoints (typestore)."""
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    pts = []
    for tfs, pos in waypoints:
        s_, ns_ = divmod(int(round(float(tfs) * 1e9)), 1_000_000_000)
        pts.append(T['trajectory_msgs/msg/JointTrajectoryPoint'](
            positions=np.array([float(pos)]), velocities=np.array([0.0]), accelerations=np.array([], float),
            effort=np.array([], float), time_from_start=T['builtin_interfaces/msg/Duration'](sec=s_, nanosec=ns_)))
    msg = T['trajectory_msgs/msg/JointTrajectory'](
        header=T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](sec=sec, nanosec=nsec), frame_id=''),
        joint_names=[joint], points=pts)
    return bytes(ts.serialize_cdr(msg, 'trajectory_msgs/msg/JointTrajectory'))


def write_run_bag(path, run: dict, storage: str = 'mcap', metadata: Mapping | None = None,
                  namespace: str = '/free0', commands=None, t_offset: float = 0.0, imu: bool = True,
                  include_sim_state: bool = True, **kw) -> Path:
    """Write an offline run (``simulate_closed_loop`` output) like the recorder would.

    ``commands``: [(start s, [(time_from_start, position), ...]), ...] -> rotation_trajectory.
    ``t_offset`` shifts all stamps (e.g. 1.7e9 for a wall-clock 'realtime' bag)."""
    t = run['t'] + t_offset
    series = dict(pressure_cmd=(t, run['p_cmd']), pressure=(t, run['p']),
                  rotation=(t, run['phi'], run['phi_dot']), reference=(t, run['ref'], run['ref_rate']),
                  extension=(t, run['s'], run['s_dot']))
    if imu:
        series['imu'] = (t, run['phi'], run['phi_dot'])
    if include_sim_state:
        series['sim_state'] = (t, run['s'], run['phi'], run['s_dot'], run['phi_dot'])
    streams = series_messages(namespace, **series)
    if commands:
        ns = namespace.rstrip('/')
        cmd_msgs = [(int(round((t_offset + st) * 1e9)), f'{ns}/rotation_trajectory',
                     'trajectory_msgs/msg/JointTrajectory', encode_trajectory(int(round((t_offset + st) * 1e9)), wp))
                    for st, wp in commands]
        streams.append(iter(cmd_msgs))
    return write_messages(path, merge_streams(streams), storage=storage, metadata=metadata, **kw)


def run_metadata(kind: str = 'steps', setpoints_deg=(50.0, 20.0, 80.0), hold: float = 3.0,
                 move_time: float = 1.5, params_set: str = 'thesis_sec6_2_40deg', kp=10342.0, ki=94803.0,
                 kd=0.0, p_max=10 * PSI, experiment='fig6_16'):
    """Run metadata in the shape the experiment runner stores (custom_data['free_bench'])."""
    sp = [math.radians(x) for x in setpoints_deg]
    cmds = [{'start': i * hold, 'waypoints': [[0.0 if kind == 'steps' else move_time, p]]} for i, p in enumerate(sp)]
    return {'experiment': experiment, 'kind': kind, 'params_set': params_set, 'duration': hold * len(sp),
            'setpoints': sp, 'commands': cmds, 'channel': 0, 'clock_mode': 'lockstep', 'graph': 'sim',
            'gains': {'kp': kp, 'ki': ki, 'kd': kd}, 'p_max': p_max}


def commands_of(meta: Mapping):
    return [(c['start'], [tuple(w) for w in c['waypoints']]) for c in meta.get('commands', [])]
