"""Razor IMU (SparkFun 9DoF Razor M0 stock CSV, or Razor AHRS ``#YPR=``): protocol and node."""
