"""The video trackers by mode name: line on a plain cap seen from below (:mod:`plain_cap`),
side view against two reference marks (:mod:`side_view`), an ArUco marker (:mod:`fiducial`).
Kept apart from :mod:`free_vision.track_modes` (the interface the trackers share), which
they import."""
from __future__ import annotations

from free_vision.fiducial import ArucoTracker
from free_vision.plain_cap import LineTracker
from free_vision.side_view import SideTracker
from free_vision.track_modes import MODES, TrackError

TRACKERS = {'line': LineTracker, 'side': SideTracker, 'aruco': ArucoTracker}
assert tuple(TRACKERS) == MODES


def make_tracker(mode: str, **options):
    """The tracker of ``mode`` (one of :data:`free_vision.track_modes.MODES`) with its options
    (see each class)."""
    cls = TRACKERS.get(mode)
    if cls is None:
        raise TrackError(f'mode must be one of {", ".join(MODES)}, got {mode!r}')
    try:
        return cls(**options)
    except TypeError as exc:
        raise TrackError(f'mode {mode}: {exc}') from None
