# FREE bench — the Bucknell / Michigan RAM Lab rig (thesis ch. 5, Table 5.1):
# four Enfield TR-025-g10-s regulators, two NI USB-6001 (one per regulator pair),
# a BNO055 / Razor / VMU931 IMU on the end cap.  Used by the `rig` and `module` graphs:
#
#   ./free launch rig    --config <this file>
#   ./free launch module --config <this file>
#
# "unconfirmed" = neither the thesis nor a datasheet documents it (see
# shared/reference/hardware-facts.md): check it on the rig before the first run.
rig_run: true            # real hardware: the simulated DAQ and emulated IMUs are refused
channel: 0               # bench channel of the single-FREE `rig` graph
record: true
use_sim_time: false

regulator:               # free_drivers/regulator_driver (channels are set by the graph)
  backend: nidaqmx
  # AO per bench channel 0..3: Dev1 drives regulators 1-2, Dev2 regulators 3-4 (thesis:
  # "one DAQ ... to each pair of pressure regulators"); which AO goes to which regulator,
  # and the device names Dev1/Dev2 (NI MAX), are unconfirmed.
  ao_channels: [Dev1/ao0, Dev1/ao1, Dev2/ao0, Dev2/ao1]
  # Regulator 0-10 V feedback on AI, referenced single-ended (RSE); the AI numbers are
  # unconfirmed (the thesis only says the DAQ Assistant receives the feedback signals).
  ai_channels: [Dev1/ai0, Dev1/ai1, Dev2/ai0, Dev2/ai1]
  ai_min_volts: -10.0    # USB-6001 AI range is ±10 V
  ai_max_volts: 10.0
  # Enfield TR: 0-10 V command and feedback <-> 0-145 psi (thesis Sec. 5.1).  Datasheet
  # not found: full scale and both scalings unconfirmed; also unconfirmed whether the TR
  # software's "TR Maximum Pressure" setting rescales the command range.
  full_scale_pa: 999739.8        # 145 psi
  volts_full_scale: 10.0
  feedback_full_scale_pa: 0.0    # 0: same as the command scaling
  feedback_volts_full_scale: 0.0
  p_max: 68947.57        # 10 psi: the bench uses ~10 % of the regulator range (Sec. 5.4)
  v_max: 0.70            # independent volt clamp (≈ 10.1 psi at 145 psi / 10 V)
  command_timeout: 0.25  # s without pressure_cmd -> vent
  rate: 100.0            # Hz, software-timed single-point AO/AI (jitter: measure it)
  smoother_half_width: 0 # the LabVIEW VI used 12 (Sec. 5.3); adds h samples of lag
  max_daq_errors: 10
  frame_id: regulator

imu:
  driver: bno055         # razor | bno055 | vmu931 | arduino
  parameters:
    # unconfirmed: the thesis read the BNO055 over I2C through an Arduino (Appendix B).
    # UART mode needs PS1 high on the breakout and a 3.3 V USB-serial adapter; the
    # port name depends on that adapter (use a udev symlink).
    port: /dev/ttyUSB0
    baudrate: 115200
    frame_id: free0_cap_imu
    rate: 100.0
    gyro_bias_duration: 2.0      # keep the FREE still for 2 s after start
    gyro_bias_max_std: 0.02
    drift_axis: ''               # 'z' removes a constant orientation drift (thesis: ~2 deg/s)
    # Covariances: no datasheet values adopted yet (all zero = unknown).
    orientation_covariance: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  # Other IMUs of Table 5.2 (swap the block above):
  #   driver: razor,   parameters: {port: /dev/ttyACM0, format: csv, layout: auto}
  #   driver: vmu931,  parameters: {port: /dev/ttyACM0, streams: [accel, gyro, quat]}
  #   driver: arduino, parameters: {port: /dev/ttyACM0, baudrate: 9600, axis: z}

controller: {}            # free_control controller parameters (its defaults otherwise);
                          # sensor_timeout defaults to 25 periods of the IMU's rate (>= 0.5 s)

module:                  # free_drivers/module_commander (`module` graph)
  free_channels: [0, 1, 2, 3]    # bench channel of FREE 1..4
  free_order: [1, 2, 3, 4]       # cyclic order around the square (Fig. 4.26): unconfirmed
  motion_pressure: 34473.8       # 5 psi
  rest_pressure: 0.0
  ramp_rate: 13789.5             # 2 psi/s
  rate: 50.0
  imu_topic: imu/data
  orientation_relative: false

recorder: {}
