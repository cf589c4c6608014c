"""Input checks shared by the control modules (plain Python)."""
import math


def finite(name: str, value) -> float:
    """``float(value)``, or a ValueError naming ``name`` if it is not a finite number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a number, got {value!r}') from None
    if not math.isfinite(v):
        raise ValueError(f'{name} must be finite, got {v!r}')
    return v
