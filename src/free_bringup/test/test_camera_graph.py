"""camera: true in the graph builders (no processes): what each graph starts and wires."""
from __future__ import annotations

import numpy as np
import pytest

from free_bringup.graph.launcher import LaunchError, apply_overrides
from free_bringup.graph.rig import rig_graph
from free_bringup.graph.sim import sim_graph, sim_sweep_graph
from free_common.image_msg import ImageFormatError, decode_image_cdr, encode_image_cdr


def _by_exe(specs):
    return {s.executable: s for s in specs}


def test_sim_graph_camera_chain_and_fused_remap(tmp_path, capsys):
    cfg = {'clock_mode': 'lockstep', 'composed': True, 'camera': True,
           'recorder': {'bag_path': str(tmp_path / 'bag')}}
    specs = sim_graph(cfg)
    assert 'lockstep_composed' not in _by_exe(specs)                 # composed has no camera chain
    assert 'distributed lockstep graph' in capsys.readouterr().err   # and says so
    exe = _by_exe(specs)
    assert {'camera_sim', 'camera_tracker', 'rotation_fusion', 'image_compressor', 'simulator'} <= set(exe)
    assert ('imu/data', 'imu/fused') in exe['controller'].remappings
    calib = str(tmp_path / 'sim_camera.yaml')
    assert exe['camera_sim'].parameters['calibration_out'] == calib == exe['camera_tracker'].parameters['calibration']
    assert exe['rotation_fusion'].required and not exe['camera_sim'].required
    topics = exe['recorder'].parameters['topics']
    assert '/free0/camera/image_raw/compressed' in topics and '/free0/imu/fused' in topics
    assert '/free0/camera/image_raw' not in topics                   # never the raw frames
    # without camera: unchanged
    plain = _by_exe(sim_graph({'clock_mode': 'lockstep', 'composed': True}))
    assert set(plain) == {'lockstep_composed'}


def test_sweep_and_rig_graphs_with_camera(tmp_path):
    exe = _by_exe(sim_sweep_graph({'clock_mode': 'lockstep', 'camera': True, 'record': False}))
    assert 'camera_sim' in exe and 'image_compressor' not in exe and not exe['pressure_schedule'].remappings
    # lockstep sweep: the camera is the measurement, every due frame is rendered and tracked
    assert exe['camera_sim'].parameters['state_queue_depth'] == 10000
    assert exe['camera_tracker'].parameters['queue_depth'] == 100
    assert exe['rotation_fusion'].parameters['history'] == 60.0
    over = _by_exe(sim_sweep_graph({'clock_mode': 'lockstep', 'camera': True, 'record': False,
                                    'camera_sim': {'state_queue_depth': 1}}))
    assert over['camera_sim'].parameters['state_queue_depth'] == 1          # a config section wins
    # the closed loop (and realtime) keeps the newest-frame semantics: no frame shows an old state late
    lock, rt = ({'clock_mode': m, 'camera': True, 'record': False} for m in ('lockstep', 'realtime'))
    for e in (_by_exe(sim_graph(dict(lock))), _by_exe(sim_graph(dict(rt))), _by_exe(sim_sweep_graph(dict(rt)))):
        assert 'state_queue_depth' not in e['camera_sim'].parameters
        assert 'queue_depth' not in e['camera_tracker'].parameters
    with pytest.raises(ValueError, match='camera_calibration'):
        rig_graph({'camera': True, 'imu': {'driver': 'bno055', 'parameters': {'port': '/dev/null'}}})
    calib = tmp_path / 'cam.yaml'
    exe = _by_exe(rig_graph({'camera': True, 'camera_calibration': str(calib),
                             'imu': {'driver': 'bno055', 'parameters': {'port': '/dev/null'}}}))
    assert exe['camera'].parameters['source'] == 'device' and 'camera_sim' not in exe
    assert exe['camera_tracker'].parameters['calibration'] == str(calib)
    assert ('imu/data', 'imu/fused') in exe['controller'].remappings


def test_camera_setting_is_checked():
    assert apply_overrides({}, ['camera=true'])['camera'] is True
    with pytest.raises(LaunchError, match='true or false'):
        apply_overrides({}, ['camera=maybe'])


def test_image_cdr_roundtrip_and_bad_input():
    img = (np.arange(48 * 64) % 251).astype(np.uint8).reshape(48, 64)
    data = encode_image_cdr(3, 500, 'cam', img, 'mono8')
    sec, nsec, fid, arr, enc = decode_image_cdr(data)
    assert (sec, nsec, fid, enc) == (3, 500, 'cam', 'mono8') and np.array_equal(arr, img)
    for bad in (data[:40], b'\x00\x01\x00\x00' + b'\xff' * 20, b''):
        with pytest.raises(ImageFormatError):
            decode_image_cdr(bad)
