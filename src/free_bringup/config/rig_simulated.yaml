# FREE bench — the rig graph WITHOUT hardware: simulated DAQ backend (a stand-in for the
# USB-6001s + Enfield TR regulators) and an emulated BNO055 on a pseudo-terminal whose
# bytes come from free_sim's FREE model driven by the measured (simulated) pressure.
# The real drivers and protocol code run unchanged; only the devices are stand-ins.
#
#   ./free launch rig --config <this file>
rig_run: false
channel: 0
record: true
use_sim_time: false

regulator:
  backend: simulated
  sim_profile: enfield_tr        # free_sim.regulator estimates (tau 30 ms, 100 psi/s ramp)
  sim_ao_bits: 12                # AO quantisation (USB-6001 resolution unconfirmed)
  sim_ai_bits: 14
  sim_ai_noise_volts: 0.0005
  full_scale_pa: 999739.8
  volts_full_scale: 10.0
  p_max: 68947.57
  v_max: 0.70
  command_timeout: 0.25
  rate: 100.0

imu:
  driver: bno055
  parameters:
    port: auto                   # a unique pty symlink per launch
    frame_id: free0_cap_imu
    rate: 100.0
    reconnect_min: 0.05
    reconnect_max: 1.0
  emulator:                      # free_sim/imu_emulator parameters
    motion: free_model
    params_set: thesis_sec6_2_40deg
    model_rate: 500.0

controller: {}           # sensor_timeout: 25 periods of the IMU rate by default (>= 0.5 s)

module:
  free_channels: [0, 1, 2, 3]
  motion_pressure: 34473.8
  ramp_rate: 13789.5

recorder: {}
