"""The simulator node's parameters as plain data (no rclpy).

The node declares them from this table (``free_common.params.declare_table``) and the
front end checks ``--set simulator.step_rate=…`` against the same table before anything
starts (``free_bringup.graph.config``).  ``p_max``, ``command_timeout`` and
``lockstep_warn_after`` are applied live; the rest are fixed at start-up (read-only).
"""
from free_common.param_table import HOT_LOOP_PARAMS, Param
from free_common.units import PSI


def _ro(*args, **kw):
    return Param(*args, read_only=True, **kw)


SIMULATOR_OWN = (
    _ro('params_set', 'thesis_sec6_2_40deg', 'FREE parameter set name (free_sim/config/free_params.yaml)'),
    _ro('params_file', '', 'YAML with parameter sets (empty: package default)'),
    _ro('clock_mode', 'realtime', 'realtime or lockstep', choices=('realtime', 'lockstep')),
    _ro('step_rate', 500.0, 'physics/sample rate, Hz', lo=1.0, hi=20000.0),
    _ro('imu_rate', 100.0, 'IMU publish rate in realtime mode, Hz (lockstep: one sample per step)',
        lo=1.0, hi=20000.0),
    _ro('imu_profile', 'bno055', 'IMU stand-in profile', choices=('ideal', 'bno055', 'razor', 'vmu931')),
    _ro('imu_seed', 1, 'seed of the IMU noise generator', lo=0, hi=2**31 - 1),
    _ro('imu_frame_id', 'free_cap_imu', 'frame_id of imu/data'),
    _ro('regulator_profile', 'enfield_tr', 'regulator stand-in', choices=('ideal', 'enfield_tr')),
    Param('p_max', 10.0 * PSI, 'pressure clamp like the rig driver, Pa', lo=0.0, hi=145.0 * PSI),
    Param('command_timeout', 0.25, 'realtime: vent when no command for this long, s', lo=0.0, hi=60.0),
    _ro('start_paused', False, 'wait for sim/run before the first step'),
    _ro('duration', 0.0, 'stop stepping after this much sim time (0: never), s', lo=0.0, hi=1e7),
    _ro('clock_period', 0.01, 'lockstep: publish /clock at most every this much sim time, s '
        '(messages carry exact stamps; /clock only drives timers)', lo=0.0, hi=1.0),
    Param('lockstep_warn_after', 2.0, 'lockstep: warn when a command is this late (wall s)', lo=0.01, hi=600.0),
    # overrides of the stand-ins' profiles (negative: keep the profile's value)
    # (the parameter file's set may give regulator_time_constant / regulator_dead_time too:
    # they replace the profile's, and these node parameters replace the file's)
    _ro('regulator_time_constant', -1.0, 'regulator lag τ, s', lo=-1.0, hi=10.0),
    _ro('regulator_dead_time', -1.0, 'regulator dead time, s', lo=-1.0, hi=1.0),
    _ro('regulator_ramp_rate', -1.0, 'regulator slew limit, Pa/s', lo=-1.0, hi=1e9),
    _ro('regulator_quantum', -1.0, 'command resolution, Pa', lo=-1.0, hi=1e5),
    _ro('imu_gyro_noise', -1.0, 'gyro white noise, rad/s', lo=-1.0, hi=10.0),
    _ro('imu_orientation_noise', -1.0, 'heading noise, rad', lo=-1.0, hi=1.0),
    _ro('imu_accel_noise', -1.0, 'accelerometer noise, m/s²', lo=-1.0, hi=100.0),
    _ro('imu_gyro_bias', -1.0, 'initial z-gyro bias, rad/s (the heading drifts by it)', lo=-1.0, hi=10.0),
    _ro('imu_gyro_bias_random_walk', -1.0, 'gyro bias random walk, rad/s/√s', lo=-1.0, hi=10.0),
)

# the profile field each override replaces
REGULATOR_OVERRIDES = {'regulator_time_constant': 'time_constant', 'regulator_dead_time': 'dead_time',
                       'regulator_ramp_rate': 'ramp_rate',
                       'regulator_quantum': 'quantum'}
IMU_OVERRIDES = {'imu_gyro_noise': 'gyro_noise', 'imu_orientation_noise': 'orientation_noise',
                 'imu_accel_noise': 'accel_noise', 'imu_gyro_bias': 'gyro_bias_initial',
                 'imu_gyro_bias_random_walk': 'gyro_bias_random_walk'}

SIMULATOR = SIMULATOR_OWN + HOT_LOOP_PARAMS
