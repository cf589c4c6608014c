"""The camera chain of a graph, as :class:`NodeSpec` lists.  No rclpy.

``camera: true`` in a graph config adds, in the channel's namespace:

* sim graphs: ``camera_sim`` (free_sim, the **simulated camera, a stand-in**; renders the
  cap from ``sim/state`` and writes its exact calibration to ``camera_calibration``) →
  ``camera_tracker`` → ``rotation_fusion``;
* the rig graph: ``camera`` (free_vision capture node, ``source: device``) → ``camera_tracker``
  (calibration YAML from ``camera_calibration``, required) → ``rotation_fusion``;
* with a recorder: ``image_compressor`` (free_vision): JPEG ``camera/image_raw/compressed``
  decimated to ``image_compressor.rate`` (5 Hz) — raw frames are never recorded.

A controller in the graph reads ``imu/fused`` (remap ``imu/data:=imu/fused``).

``every_frame`` (the open-loop lockstep sweep: the camera is the measurement, no loop is
closed on it): the simulator does not wait for the camera, so the stand-in queues the
states (``state_queue_depth``) and renders every frame due in state time, late in wall time
when it is behind; the tracker queues the frames; the fusion (only recorded there) keeps a
long IMU history and timeout so late frames are still fused.  The experiment runner waits
at the end until the last due frame was rendered (``camera/camera_info`` stamps).
Per-node parameters: config sections ``camera_sim``, ``camera_driver`` (the rig's camera node), ``camera_tracker``,
``rotation_fusion``, ``image_compressor``.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from free_bringup.graph.spec import NodeSpec, merged

# what the camera chain publishes (relative to the channel namespace): recorded with it
CAMERA_TOPICS = ['camera/image_raw/compressed', 'camera/rotation', 'camera/extension', 'camera/cap_pose',
                 'camera/quality', 'imu/fused', 'fusion/state']
FUSED_REMAP = ('imu/data', 'imu/fused')


def enabled(cfg: dict) -> bool:
    v = cfg.get('camera', False)
    if isinstance(v, str):
        if v.strip().lower() not in ('true', 'false', 'yes', 'no', '1', '0', ''):
            raise ValueError(f'camera: expected true or false, got {v!r}')
        return v.strip().lower() in ('true', 'yes', '1')
    return bool(v)


def sim_calibration_path(cfg: dict) -> str:
    """Where the stand-in writes (and the tracker reads) the simulated camera's calibration:
    ``camera_calibration``, else next to the run's bag, else a per-process temp file."""
    if cfg.get('camera_calibration'):
        return str(Path(cfg['camera_calibration']).expanduser().resolve())
    bag = (cfg.get('recorder') or {}).get('bag_path')
    if bag:
        return str(Path(bag).expanduser().resolve().parent / 'sim_camera.yaml')
    return os.path.join(tempfile.gettempdir(), f'free_sim_camera_{os.getpid()}.yaml')


# every_frame: sim/state queued by the stand-in (10000 = 100 s of 100 Hz states behind), frames
# by the tracker (100 x 300 kB), IMU history / camera timeout of the (recorded-only) fusion
EVERY_FRAME = {'camera_sim': {'state_queue_depth': 10000}, 'camera_tracker': {'queue_depth': 100},
               'rotation_fusion': {'history': 60.0, 'camera_timeout': 30.0}}


def camera_chain(cfg: dict, ns: str, simulated: bool, use_sim_time: bool = False,
                 every_frame: bool = False) -> list[NodeSpec]:
    common = {'use_sim_time': bool(use_sim_time)}
    extra = EVERY_FRAME if every_frame and simulated else {}
    if simulated:
        calib = sim_calibration_path(cfg)
        source = NodeSpec('free_sim', 'camera_sim', 'camera_sim', ns,
                          merged(merged(common, {'fps': 15.0, 'calibration_out': calib, **extra.get('camera_sim', {})}),
                                 cfg.get('camera_sim')))
        source.parameters['calibration_out'] = calib      # the tracker must read what the stand-in writes
        wait = 30.0                                        # the stand-in writes it at its start
    else:
        calib = cfg.get('camera_calibration') or (cfg.get('camera_tracker') or {}).get('calibration')
        if not calib:
            raise ValueError('camera: true on the rig graph needs camera_calibration: <calibration YAML> '
                             '(free_vision camera_calibrate) in the rig config')
        calib = str(Path(calib).expanduser().resolve())
        source = NodeSpec('free_vision', 'camera', 'camera', ns,
                          merged(merged(common, {'source': 'device', 'calibration': calib}), cfg.get('camera_driver')))
        wait = 0.0
    tracker = NodeSpec('free_vision', 'camera_tracker', 'camera_tracker', ns,
                       merged(merged(common, {'calibration_wait': wait, **extra.get('camera_tracker', {})}),
                              cfg.get('camera_tracker')))
    tracker.parameters['calibration'] = calib
    fusion = NodeSpec('free_vision', 'rotation_fusion', 'rotation_fusion', ns,
                      merged(merged(common, extra.get('rotation_fusion', {})), cfg.get('rotation_fusion')))
    specs = [tracker, fusion, source]      # the tracker before the camera: no frame lost at start
    if cfg.get('record', True):
        specs.append(NodeSpec('free_vision', 'image_compressor', 'image_compressor', ns,
                              merged(common, cfg.get('image_compressor'))))
    # a camera (or tracker, compressor) that stops is not the end of the run: the fusion
    # degrades to IMU only (warning, diagnostics WARN) and the controller goes on; the
    # fusion itself is required — the controller reads imu/fused
    for spec in specs:
        spec.required = spec is fusion
    return specs
