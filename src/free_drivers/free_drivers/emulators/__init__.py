"""Byte-exact device emulators on pseudo-terminals — named STAND-INS for tests and dry runs.

Each emulator opens a pty (``os.openpty``), optionally exposes its slave under a fixed
symlink path (``link_path``) that the driver opens with pyserial, and speaks the device's
wire protocol from a thread.  ``unplug()`` closes the pty (the driver sees EIO, like a
pulled USB cable) and removes the symlink; ``replug()`` creates a new pty and re-points
the symlink.  Faults can be injected (garbage, truncated/oversized/corrupted frames, and
per device: BNO055 status 0x07 over-runs, wrong CHIP_ID, …).

They are never part of a rig configuration (``graphs_rig`` refuses an emulator in a
``rig_run`` config).  ``python -m free_drivers.emulators`` / ``device_emulator`` runs one as
a process (see :mod:`free_drivers.emulators.cli`).
"""
from .arduino import ArduinoEmulator
from .base import DeviceEmulator
from .bno055 import Bno055Emulator
from .motion import ConstantRateMotion, FollowMotion, SineMotion, StaticMotion
from .pty_port import PtyPort
from .razor import RazorEmulator
from .razor_ahrs import RazorAhrsEmulator
from .vmu931 import Vmu931Emulator

EMULATORS = {'razor': RazorEmulator, 'razor_ahrs': RazorAhrsEmulator, 'bno055': Bno055Emulator,
             'vmu931': Vmu931Emulator,
             'arduino': ArduinoEmulator}

__all__ = ['PtyPort', 'DeviceEmulator', 'RazorEmulator', 'RazorAhrsEmulator', 'Bno055Emulator',
           'Vmu931Emulator',
           'ArduinoEmulator', 'StaticMotion', 'ConstantRateMotion', 'SineMotion', 'FollowMotion', 'EMULATORS']
