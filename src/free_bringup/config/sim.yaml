# Simulation graph for one channel (/free0): simulator + controller + recorder.
# Any value can be overridden on the command line: --set controller.kp=20000
channel: 0
# realtime (wall clock): a launched graph runs and records at once.
# lockstep (sim owns /clock, reproducible; experiments use it): starts paused until
# sim/run (std_msgs/Bool, transient local) is true — ./free experiment publishes it.
clock_mode: realtime
paused: false               # realtime: true waits for sim/run before the first step
record: true
simulator:
  params_set: thesis_sec6_2_40deg
  step_rate: 500.0          # Hz; in lockstep also the control rate (one command per sample)
  imu_rate: 500.0           # Hz (realtime mode)
  imu_profile: bno055       # ideal | bno055 | razor | vmu931
  imu_seed: 1
  regulator_profile: enfield_tr   # ideal | enfield_tr
controller:
  params_set: thesis_sec6_2_40deg
  winding_handedness: auto  # left (Γ<0: turns positive under pressure) | right | auto (from Γ)
  kp: 10342.0
  ki: 94803.0
  kd: 0.0
  rate: 500.0
  anti_windup: conditional
  derivative_mode: measurement
  # sensor_timeout: default 25 IMU periods (free_common.contract.sensor_timeout_for)
recorder:
  storage: mcap
