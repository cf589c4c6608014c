"""Offline analysis of bench runs: plain Python (numpy / scipy / matplotlib), no rclpy.

Usable from a plain Python session on a laptop with only its dependencies (rosbags, mcap,
numpy, scipy, matplotlib, PyYAML, and the pure-Python parts of free_common / free_sim /
free_control).  ``test_layering`` holds it to that.

* :mod:`free_analysis.bag` — bag I/O: fast reader (MCAP / sqlite3), writer, synthetic runs,
  recovery of a killed recorder's bag, info / export tools
* :mod:`.signals`  a run's signals on one time base
* :mod:`.metrics`  step and tracking metrics (rise, overshoot, settling, RMSD)
* :mod:`.outputs`  JSON / PNG written whole or not at all, the one figure set-up
* :mod:`.report`   metrics.json + plot.png of a run directory (``./free report``)
* :mod:`.sweep`    static sweep statistics and plots (Figs. 6.1-6.5)
* :mod:`.identify` stiffness / damping / regulator parameters from bags
* :mod:`.validate` open-loop model validation against a bag's measured pressure
* :mod:`.compare`  two runs overlaid, normalised RMSD (thesis Eq. 6.3)
"""
