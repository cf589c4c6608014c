"""Unit constants shared by the drivers (SI inside, REP 103)."""
import math

PSI = 6894.757293168361          # Pa per psi
STANDARD_GRAVITY = 9.80665       # m/s² per g
DEG = math.pi / 180.0            # rad per degree
