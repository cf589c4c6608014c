"""Rig drivers: per device a protocol module (plain Python, no rclpy) and its node.

* :mod:`.regulator` — Enfield TR regulators through NI USB-6001 DAQs (``daq``: backends,
  ``scaling``, ``smoothing``, ``logic``: the safety clamps; ``node``: the lifecycle driver)
* :mod:`.razor`, :mod:`.bno055`, :mod:`.vmu931`, :mod:`.arduino` — serial IMUs
  (``protocol`` and ``node`` each; shared: :mod:`.imu_node`, :mod:`.gyro_bias`,
  :mod:`.serial_link`, :mod:`.line_framer`, :mod:`.device_clock`)
* :mod:`.module` — the four-FREE module commander (``motions``, ``node``)
* :mod:`.emulators` — byte-exact pty emulators of the serial devices (STAND-INS, tests)

Nothing here imports the simulator: simulated stand-ins that need physics (the simulated
DAQ backend, the IMU emulator node) live in ``free_sim`` and plug in through the
``free_drivers.daq_backends`` entry-point group or the graph.
"""
