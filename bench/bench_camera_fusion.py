#!/usr/bin/env python3
"""5-minute closed loop on fused rotation with an IMU drifting 1 °/min.

In-process (the graph's fusion node runs the same RotationFusion): the pure FREE model
(``free_sim.model.FreeModel``, thesis_sec6_2_40deg) under the Fig. 6.16 PI controller
(kp 10342 Pa/rad, ki 94803 Pa/(rad·s), output clamped to 0-10 psi, as bench_model.py) at
the IMU rate (500 Hz, the bench's control rate): the Fig. 6.16 steps (50°, 20°, 80°, 3 s
each), then 50° held to the end of 5 minutes of simulated time.  The IMU stand-in
(``free_sim.imu_model.ImuModel``) has a constant gyro bias of 1 °/min (its heading
drifts 5° in 5 min), 0.05° heading noise.  Two runs:

* **IMU only**: the loop closes on the IMU's twist angle, zeroed at start (as the
  controller does) — the drift goes straight into the FREE's true rotation;
* **fused**: the loop closes on :class:`RotationFusion`'s output; the camera is the
  whole camera chain in-process — frames rendered by the simulated camera (stand-in:
  tilt, blur, noise, lighting, 3 % occlusions) at ``--camera-rate`` Hz, tracked by
  :class:`CapTracker` with a calibration from images, delivered ``--latency`` s after
  their exposure stamp (the fusion compensates by the stamps).

Figure: |true φ − set-point| at the end (mean of the final 0.1 s) in both runs.
Target: fused ≤ 0.3°, IMU only ≥ 5°.  The IMU-only error *is* the accumulated drift,
1 °/min × 5 min = 5° less what accrued during the final averaging window, so that check
accepts ≥ 4.95° (it tells that the drift went uncorrected, not a tuning margin).

    python bench/bench_camera_fusion.py [--minutes 5] [--camera-rate 15] [--latency 0.04]
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for pkg in ('free_common', 'free_sim', 'free_vision'):
    sys.path.insert(0, str(ROOT / 'src' / pkg))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import figure  # noqa: E402
from bench_camera_tracker import procedure_calibration  # noqa: E402
from free_vision.fusion import RotationFusion  # noqa: E402
from free_vision.tracker import CapTracker  # noqa: E402
from machine import machine_line  # noqa: E402

from free_common.imu_types import twist_angle  # noqa: E402
from free_sim.camera_render import CapRenderer, SimCamera  # noqa: E402
from free_sim.imu_model import ImuModel, ImuNoise  # noqa: E402
from free_sim.model import PSI, FreeModel, load_parameter_set  # noqa: E402

DEG = math.pi / 180
KP, KI = 10342.0, 94803.0        # Fig. 6.16 (experiments.yaml)
P_MAX = 10 * PSI


def setpoint_at(t, final):
    return (50.0 * DEG, 20.0 * DEG, 80.0 * DEG)[int(t // 3.0)] if t < 9.0 else final


def run(minutes, setpoint, imu_rate, camera, camera_rate, latency, seed=0):
    p = load_parameter_set('thesis_sec6_2_40deg')
    model = FreeModel(p)
    imu = ImuModel(ImuNoise(orientation_noise=0.05 * DEG, gyro_noise=0.05 * DEG,
                            gyro_bias_initial=1.0 * DEG / 60.0, rate_hz=imu_rate), seed=seed)
    dt = 1.0 / imu_rate
    n = int(minutes * 60 * imu_rate)
    fusion = RotationFusion(camera_timeout=0.5)
    renderer = tracker = None
    if camera:
        cam = SimCamera(tilt=4 * DEG, occlusion_probability=0.03)
        tracker = CapTracker(procedure_calibration(cam))
        renderer = CapRenderer(cam, seed=seed + 7)
    queue = []           # camera samples in flight: (delivery time, stamp, φ, var)
    next_frame = 0.0
    zero = None
    integ = 0.0
    pressure = 0.0
    truth = []
    found = frames = 0
    for k in range(n):
        t = k * dt
        s, phi, _, w = model.state
        s_dd, phi_dd = model.last_accelerations
        sample = imu.measure(phi, w, s_dd, phi_dd, dt)
        phi_imu = twist_angle(sample.orientation)
        if camera and t >= next_frame - 1e-12:
            next_frame += 1.0 / camera_rate
            img, _ = renderer.render(phi, s, t=t, index=frames, phi_dot=w)
            frames += 1
            res = tracker.track(img)
            if res.found:
                found += 1
                queue.append((t + latency, t, res.rotation, res.var_rotation))
        for item in [q for q in queue if q[0] <= t + 1e-12]:
            fusion.add_camera(item[1], item[2], item[3])
            queue.remove(item)
        fused = fusion.add_imu(t, phi_imu, sample.angular_velocity[2])
        if camera:
            meas = fused.rotation
        else:
            if zero is None:
                zero = phi_imu
            meas = math.remainder(phi_imu - zero, 2 * math.pi)
        err = setpoint_at(t, setpoint) - meas
        u = KP * err + KI * integ
        if 0.0 < u < P_MAX or (u >= P_MAX and err < 0) or (u <= 0 and err > 0):
            integ += err * dt          # conditional integration (anti-windup at the clamp)
        pressure = min(max(u, 0.0), P_MAX)
        model.step(pressure, dt)
        truth.append(model.state[1])
    last = np.array(truth[-max(1, imu_rate // 10):])     # the final 0.1 s (IMU noise averaged)
    return abs(float(np.mean(last)) - setpoint), frames, found, fusion.status() | {
        'not_found': tracker.counts.as_dict() if tracker else {}}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--minutes', type=float, default=5.0)
    ap.add_argument('--setpoint-deg', type=float, default=50.0, help='held after the Fig. 6.16 steps')
    ap.add_argument('--imu-rate', type=int, default=500)
    ap.add_argument('--camera-rate', type=float, default=15.0)
    ap.add_argument('--latency', type=float, default=0.04)
    a = ap.parse_args(argv)
    print(machine_line())
    sp = a.setpoint_deg * DEG
    print(f'closed loop {a.minutes:g} min at {a.imu_rate} Hz, set-point {a.setpoint_deg:g}°, IMU drift 1 °/min, '
          f'camera {a.camera_rate:g} Hz (rendered + tracked), latency {a.latency * 1e3:.0f} ms')
    t0 = time.perf_counter()
    e_imu, *_ = run(a.minutes, sp, a.imu_rate, False, a.camera_rate, a.latency)
    t1 = time.perf_counter()
    e_fused, frames, found, st = run(a.minutes, sp, a.imu_rate, True, a.camera_rate, a.latency)
    t2 = time.perf_counter()
    print(f'IMU only : final |φ - φ_d| = {math.degrees(e_imu):.3f}°   ({t1 - t0:.0f} s to compute)')
    print(f'fused    : final |φ - φ_d| = {math.degrees(e_fused):.3f}°   ({t2 - t1:.0f} s to compute; camera frames '
          f'{frames}, tracked {found}, not found {st["not_found"]}; estimated drift '
          f'{st["drift_rate_deg_per_min"]:.3f} °/min, '
          f'camera samples rejected {st["camera_rejected"]})')
    drift = 1.0 * a.minutes
    ok = math.degrees(e_fused) <= 0.3 and math.degrees(e_imu) >= drift - 0.05
    lab = (f'closed loop {a.minutes:g} min (simulated) at 50°, IMU drifting 1 °/min, camera {a.camera_rate:g} Hz, '
           f'{a.latency * 1e3:.0f} ms latency')
    figure('fusion.fused', f'{lab}, on fused rotation: final |φ − φ_d|', math.degrees(e_fused), '°', digits=3,
           target=('<=', 0.3))
    figure('fusion.imu_only', f'{lab}, on the IMU alone: final |φ − φ_d|', math.degrees(e_imu), '°', digits=3,
           target=('>=', drift - 0.05))
    print(machine_line())
    print(f'targets (fused ≤ 0.3°; IMU only ≥ the accumulated drift {drift:g}° - 0.05°): '
          + ('met' if ok else 'NOT met'))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
