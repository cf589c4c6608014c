"""An absurd set-point in a running realtime sim graph (real processes, real DDS).

Before: 1e6 rad on ``rotation_setpoint`` drove the simulated FREE out of its model's domain
14 times (one log line each) while the controller reported RUN; its unwrapped rotation was
left at 60-157 rad, so a later 80 deg set-point commanded 0 Pa forever.  Now the set-point
is clamped to the reachable range (counted in /diagnostics); if the FREE still runs away
past its fold the controller faults (0 Pa) and the simulator says so once; after
``~/enable`` an 80 deg set-point is reached.
"""
from __future__ import annotations

import math
import os
import sys
import time

import pytest

sys.path.insert(0, os.path.dirname(__file__))
from test_controller_pause import Probe  # noqa: E402
from test_lifetime import FrontEnd  # noqa: E402

pytestmark = pytest.mark.system
MODE_FAULT = 2.0


class SimProbe(Probe):
    def __init__(self, context):
        super().__init__(context)
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState
        from std_srvs.srv import SetBool

        from free_common import contract
        from free_control.loop import STATE_NAMES
        self.sim, self.mode, self.diag = [], [], {}
        mode = STATE_NAMES.index('mode')
        self.node.create_subscription(JointState, '/free0/sim/state',
                                      lambda m: self.sim.append((time.monotonic(), m.position[1])),
                                      contract.BENCH_QOS)
        self.node.create_subscription(JointState, '/free0/controller/state',
                                      lambda m: self.mode.append((time.monotonic(), m.position[mode])),
                                      contract.BENCH_QOS)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, contract.DIAG_QOS)
        self.enable_cli = self.node.create_client(SetBool, '/free0/controller/enable')
        self.SetBool = SetBool

    def _on_diag(self, msg):
        for st in msg.status:
            self.diag[st.name] = {kv.key: kv.value for kv in st.values}

    def diag_of(self, part):
        return next((v for k, v in self.diag.items() if part in k), {})


def test_absurd_setpoint_is_clamped_and_the_controller_never_runs_on_a_runaway(rclpy_context, tmp_path):
    out = tmp_path / 'run'
    fe = FrontEnd(['launch', 'sim', '--no-record', '--out', str(out)])
    probe = SimProbe(rclpy_context)
    try:
        fe.wait_for(lambda: 'graph running' in fe.text(), 120.0, 'the sim graph running')
        probe.wait(lambda: len(probe.sim) > 50 and probe.pub.get_subscription_count() > 0, 30.0, 'sim/state')
        t0 = time.monotonic()
        probe.setpoint(1e6)
        probe.wait(lambda: int(probe.diag_of('controller').get('clamped_targets', '0')) >= 1, 30.0,
                   'the clamped set-point in the controller diagnostics')
        hi = float(probe.diag_of('controller')['reachable_max_rad'])
        assert math.radians(90.0) < hi < math.radians(200.0)
        # 6 s of the step (sim time = wall time here): the FREE settles near hi, or it ran
        # away past the fold and the controller faulted
        probe.wait(lambda: probe.sim[-1][0] > t0 + 6.0, 30.0, '6 s of the step')
        faulted = any(v == MODE_FAULT for t, v in probe.mode if t > t0)
        away = max(abs(v) for t, v in probe.sim if t > t0)
        print(f'absurd set-point: faulted={faulted}, |phi| max {away:.2f} rad, reachable {hi:.2f} rad')
        assert faulted or away < hi + 0.5, f'controller never faulted, the FREE reached {away:.2f} rad'
        if faulted:
            assert 'plant fault' in probe.diag_of('controller').get('last_fault', '') or \
                'plant fault' in fe.text() + _log(out, 'controller')
        sim_log = _log(out, 'simulator')
        assert sim_log.count('left its domain') <= 1, sim_log
        # the operator re-enables and asks for 80 deg: the FREE gets there
        assert probe.enable_cli.wait_for_service(10.0)
        fut = probe.enable_cli.call_async(probe.SetBool.Request(data=True))
        probe.wait(fut.done, 10.0, '~/enable answered')
        t1 = time.monotonic()
        target = math.radians(80.0)
        probe.setpoint(target)
        probe.wait(lambda: probe.sim[-1][0] > t1 + 5.0, 30.0, '5 s of the 80 deg step')
        last = [v for t, v in probe.sim if t > t1 + 4.0]
        assert last and abs(sum(last) / len(last) - target) < math.radians(5.0), \
            f'80 deg not reached: {math.degrees(sum(last) / len(last)):.1f} deg'
        assert probe.mode[-1][1] != MODE_FAULT
    finally:
        probe.close()
        fe.kill()


def _log(out, name):
    p = next(iter((out / 'logs').glob(f'*{name}*.log')), None)
    return p.read_text() if p is not None else ''
