"""Unit constants shared by every package (SI inside, REP 103).  Define them here only."""
import math

PSI = 6894.757293168361          # Pa per psi (exact: 0.45359237 kg·9.80665 m/s² / 0.0254² m²)
STANDARD_GRAVITY = 9.80665       # m/s² per g
DEG = math.pi / 180.0            # rad per degree


def positive_finite(text) -> float:
    """argparse ``type=`` for rates and factors: a finite number > 0 (``0``, ``inf``, ``nan`` refused)."""
    import argparse
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f'must be a finite number > 0, got {text}')
    return v
