"""module_commander as a process: named motions → four pressure_cmd streams, orientation."""

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped
from sensor_msgs.msg import FluidPressure, Imu
from std_msgs.msg import Float64MultiArray, String

from free_common import contract
from free_common.imu_types import quat_from_euler_zyx
from free_common.units import PSI

pytestmark = pytest.mark.system
WAIT = 30.0      # s: generous (shared 2-core machine); a condition ends each wait early


def test_motions_ramps_individual_pressures_and_orientation(spawn, probe):
    cmds = {c: probe.collect(FluidPressure, f'/free{c}/pressure_cmd') for c in range(4)}
    orient = probe.collect(Vector3Stamped, '/module/orientation')
    node = spawn('module_commander', {'ramp_rate': 8 * PSI, 'motion_pressure': 4 * PSI,
                                      'imu_topic': 'imu/data'}, namespace='/module')
    motion = probe.node.create_publisher(String, '/module/motion', contract.BENCH_QOS)
    press = probe.node.create_publisher(Float64MultiArray, '/module/pressures', contract.BENCH_QOS)
    imu = probe.node.create_publisher(Imu, '/module/imu/data', contract.BENCH_QOS)
    probe.spin_until(lambda: all(cmds[c] for c in range(4)), WAIT, 'pressure_cmd on all channels')
    assert {cmds[c][-1][1].fluid_pressure for c in range(4)} == {0.0}     # vented at start

    def last(c):
        return cmds[c][-1][1].fluid_pressure
    probe.spin_until(lambda: motion.get_subscription_count() > 0, WAIT, 'motion subscriber')
    motion.publish(String(data='case2_13'))                             # diagonal pair
    probe.spin_until(lambda: last(0) == pytest.approx(4 * PSI) and last(2) == pytest.approx(4 * PSI),
                     WAIT, 'FREE 1 and 3 at 4 psi')
    ramp = [m.fluid_pressure for _, m in cmds[0] if 0 < m.fluid_pressure < 4 * PSI]
    assert len(ramp) >= 3              # ramped, not stepped (0.5 s ramp at 50 Hz: ~25 values)
    assert last(1) == 0.0 and last(3) == 0.0
    diags = probe.collect(DiagnosticArray, '/diagnostics')
    motion.publish(String(data='case9_99'))                              # refused, nothing changes
    motion.publish(String(data='case5_124 13789.5'))                     # three FREEs at 2 psi
    probe.spin_until(lambda: [round(last(c)) for c in range(4)] == [13790, 13790, 0, 13790], WAIT,
                     'case5_124 at 2 psi')
    press.publish(Float64MultiArray(data=[1000.0, 2000.0, 3000.0, 99 * PSI]))
    probe.spin_until(lambda: [round(last(c)) for c in range(4)] == [1000, 2000, 3000, round(10 * PSI)],
                     WAIT, 'individual pressures (clamped at p_max)')
    motion.publish(String(data='vent'))
    probe.spin_until(lambda: [last(c) for c in range(4)] == [0.0] * 4, WAIT, 'vent')
    m = Imu()
    q = quat_from_euler_zyx(0.3, -0.2, 0.1)
    m.orientation.w, m.orientation.x, m.orientation.y, m.orientation.z = q
    probe.spin_until(lambda: imu.get_subscription_count() > 0, WAIT, 'imu subscriber')
    imu.publish(m)
    probe.spin_until(lambda: orient, WAIT, 'module/orientation')
    v = orient[-1][1].vector
    assert (v.x, v.y, v.z) == pytest.approx((0.1, -0.2, 0.3))
    log = node.log()
    line = next(ln for ln in log.splitlines() if "motion 'case9_99' refused: unknown motion" in ln)
    for known in ('case1_1234', 'case2_13', 'case5_123', 'vent'):     # the known motions are named
        assert known in line, line

    def unknown_count():
        for _, arr in diags:
            for st in arr.status:
                vals = {kv.key: kv.value for kv in st.values}
                if 'dropped_unknown_motion' in vals:
                    return int(vals['dropped_unknown_motion'])
        return 0
    probe.spin_until(lambda: unknown_count() >= 1, WAIT, 'dropped_unknown_motion on /diagnostics')
