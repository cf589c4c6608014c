"""Simulated camera (stand-in) node: sim/state ground truth → rendered camera/image_raw.

A stand-in for SIL only — never part of a rig graph.  Subscribes to the simulator's
``sim/state`` (JointState ['extension', 'rotation']) and renders, at most every 1/``fps``
s of *state time*, the end cap at that state with :class:`free_sim.camera_render.CapRenderer`
(tilted camera, blur, noise, lighting change, occasional occlusion; deterministic with
``seed``: frame i is the same image for the same state).  Each frame carries the
state's stamp, so the chain camera → tracker → fusion → controller runs in lockstep
(sim time) and in realtime alike.  It subscribes keep-last 1: when rendering cannot keep
up (a loaded machine) frames are dropped, as a real camera drops them — a frame never
shows an old state late.  ``state_queue_depth`` > 1 queues that many states instead:
then every frame due in state time is rendered, late in wall time when the renderer is
behind (a measurement-only lockstep run, e.g. the static sweep: the simulator does not
wait for the camera, so without the queue a fast lockstep left holds without frames).
``calibration_out`` writes the simulated camera's exact calibration YAML at start (what
the tracker loads in SIL).

All parameters are read-only (start-up configuration).
"""
from __future__ import annotations

import math
import time

from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, JointState

from free_common import contract
from free_common.diagnostics import OK, WARN, RateMeter, StatusPublisher
from free_common.image_msg import encode_image_cdr
from free_common.node_main import run_node
from free_common.params import ParamHelper
from free_common.qos import IMAGE_QOS, latest_qos
from free_sim.camera_render import CapRenderer, SimCamera, write_true_calibration


class CameraSimNode(Node):
    def __init__(self, **kwargs):
        super().__init__('camera_sim', **kwargs)
        P = ParamHelper(self)
        d = P.declare
        self.fps = d('fps', 30.0, 'frame rate in state time, Hz', lo=0.1, hi=1000.0, read_only=True)
        base = SimCamera()
        cam = base.replace(
            width=d('width', base.width, 'image width, px', lo=64, hi=4096, read_only=True),
            height=d('height', base.height, 'image height, px', lo=64, hi=4096, read_only=True),
            focal_px=d('focal_px', base.focal_px, 'focal length, px', lo=10.0, hi=1e5, read_only=True),
            distance=d('distance', base.distance, 'camera to cap centre, m', lo=0.03, hi=5.0, read_only=True),
            tilt=math.radians(d('tilt_deg', math.degrees(base.tilt), 'camera tilt vs the FREE axis, deg',
                                lo=0.0, hi=60.0, read_only=True)),
            blur_sigma=d('blur_sigma', base.blur_sigma, 'defocus blur σ, px', lo=0.0, hi=20.0, read_only=True),
            noise_sigma=d('noise_sigma', base.noise_sigma, 'sensor noise σ, grey levels', lo=0.0, hi=100.0,
                          read_only=True),
            light_gain_amplitude=d('light_gain_amplitude', base.light_gain_amplitude, 'brightness drift, ±',
                                   lo=0.0, hi=0.9, read_only=True),
            occlusion_probability=d('occlusion_probability', base.occlusion_probability,
                                    'probability of an occluded frame', lo=0.0, hi=1.0, read_only=True))
        seed = d('seed', 0, 'random seed (noise, occlusions)', lo=0, hi=2**31 - 1, read_only=True)
        self.frame_id = d('frame_id', 'camera_optical', 'frame_id of the images', read_only=True)
        out = d('calibration_out', '', 'write the exact calibration YAML here at start (\'\' = no)',
                read_only=True)
        diag_period = d('diagnostics_period', 1.0, 'diagnostics period, s', lo=0.05, hi=60.0, read_only=True)
        depth = d('state_queue_depth', 1, 'sim/state queue: 1 = render the newest state (drop frames when '
                  'behind, realtime semantics); N = queue N states and render every due frame, late if '
                  'need be (measurement-only lockstep runs)', lo=1, hi=100000, read_only=True)
        self.renderer = CapRenderer(cam, seed=seed)
        if out:
            write_true_calibration(cam, out)
        self.info = CameraInfo()
        self.info.header.frame_id = self.frame_id
        self.info.width, self.info.height = cam.width, cam.height
        self.info.distortion_model = 'plumb_bob'
        self.info.d = [float(x) for x in cam.dist_coeffs()]
        k = cam.camera_matrix()
        self.info.k = [float(x) for x in k.ravel()]
        self.info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        self.info.p = [k[0, 0], 0.0, k[0, 2], 0.0, 0.0, k[1, 1], k[1, 2], 0.0, 0.0, 0.0, 1.0, 0.0]
        self.pub = self.create_publisher(Image, contract.CAMERA_IMAGE, IMAGE_QOS)
        self.info_pub = self.create_publisher(CameraInfo, contract.CAMERA_INFO, IMAGE_QOS)
        self.status_pub = StatusPublisher(self, 'simulated camera (stand-in)')
        # newest state only (depth 1): a camera that cannot keep up drops frames, it never lags
        # behind; depth N: every due frame, lagging behind if need be
        self.create_subscription(JointState, contract.SIM_STATE, self._on_state, latest_qos(depth))
        self.create_timer(diag_period, self._diagnostics)
        self.rate = RateMeter()
        self.index = 0
        self.next_due = None
        self.dropped = 0
        self.occluded = 0
        self.render_ms = 0.0
        self.last_stamp = -1.0
        self.get_logger().info(
            f'simulated camera (stand-in): {cam.width}x{cam.height} @ {self.fps:g} Hz of state time, '
            f'tilt {math.degrees(cam.tilt):.1f}°, noise {cam.noise_sigma:g}, blur {cam.blur_sigma:g} px, '
            f'occlusions {cam.occlusion_probability:g}' + (f'; calibration → {out}' if out else '')
            + ('' if depth == 1 else f'; every due frame rendered (sim/state queue {depth})'))

    def _on_state(self, msg: JointState):
        try:
            i_s = list(msg.name).index(contract.JOINT_EXTENSION)
            i_p = list(msg.name).index(contract.JOINT_ROTATION)
            s, phi = float(msg.position[i_s]), float(msg.position[i_p])
            phi_dot = float(msg.velocity[i_p]) if len(msg.velocity) > i_p else 0.0
        except (ValueError, IndexError):
            self.dropped += 1
            return
        if not (math.isfinite(s) and math.isfinite(phi)):
            self.dropped += 1
            return
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        if self.next_due is not None and t < self.next_due - 1e-9:
            if t < self.next_due - 2.0 / self.fps:      # time went back (a new run): start again
                self.next_due = None
            else:
                return
        self.next_due = t + 1.0 / self.fps if self.next_due is None else max(self.next_due + 1.0 / self.fps, t)
        t0 = time.perf_counter()
        img, info = self.renderer.render(phi, s, t=t, index=self.index, phi_dot=phi_dot)
        self.render_ms = (time.perf_counter() - t0) * 1e3
        self.index += 1
        self.occluded += int(info['occluded'])
        sec, nsec = msg.header.stamp.sec, msg.header.stamp.nanosec
        self.pub.publish(encode_image_cdr(sec, nsec, self.frame_id, img, 'mono8'))
        self.info.header.stamp = msg.header.stamp
        self.info_pub.publish(self.info)
        self.last_stamp = t
        self.rate.tick()

    def _diagnostics(self):
        rate = self.rate.sample()
        vals = {'rate_hz': rate, 'frames': self.rate.total, 'occluded_frames': self.occluded,
                'last_frame_stamp': self.last_stamp,
                'dropped_states': self.dropped, 'render_ms': self.render_ms, 'stand_in': True}
        level, msg = (OK, f'rendering {rate:.1f} Hz (stand-in)') if rate > 0 else (WARN, 'no sim/state')
        self.status_pub.publish(level, msg, vals)


def main(args=None):
    return run_node(lambda: CameraSimNode(), 'camera_sim', args)


if __name__ == '__main__':
    raise SystemExit(main())
