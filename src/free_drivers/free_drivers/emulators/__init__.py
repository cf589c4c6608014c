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
from free_drivers.emulators.arduino import ArduinoEmulator
from free_drivers.emulators.base import DeviceEmulator
from free_drivers.emulators.bno055 import Bno055Emulator
from free_drivers.emulators.motion import ConstantRateMotion, FollowMotion, SineMotion, StaticMotion
from free_drivers.emulators.pty_port import PtyPort
from free_drivers.emulators.razor import RazorEmulator
from free_drivers.emulators.razor_ahrs import RazorAhrsEmulator
from free_drivers.emulators.vmu931 import Vmu931Emulator

EMULATORS = {'razor': RazorEmulator, 'razor_ahrs': RazorAhrsEmulator, 'bno055': Bno055Emulator,
             'vmu931': Vmu931Emulator,
             'arduino': ArduinoEmulator}

__all__ = ['PtyPort', 'DeviceEmulator', 'RazorEmulator', 'RazorAhrsEmulator', 'Bno055Emulator',
           'Vmu931Emulator',
           'ArduinoEmulator', 'StaticMotion', 'ConstantRateMotion', 'SineMotion', 'FollowMotion', 'EMULATORS']
