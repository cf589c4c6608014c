"""Unit constants shared by every package (SI inside, REP 103).  Define them here only."""
import math

PSI = 6894.757293168361          # Pa per psi (exact: 0.45359237 kg·9.80665 m/s² / 0.0254² m²)
STANDARD_GRAVITY = 9.80665       # m/s² per g
DEG = math.pi / 180.0            # rad per degree
