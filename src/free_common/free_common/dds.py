"""The DDS settings every process of a bench graph runs with (no rclpy import).

:data:`PROFILE` is a Fast DDS XML profile (rmw_fastrtps, ROS 2 Jazzy's default middleware)
with a 100 ms heartbeat period for reliable writers instead of Fast DDS's 3 s (a reader
acknowledges samples only in reply to a heartbeat, so with the default every
``wait_for_all_acked`` — the experiment's commands reaching the controller, a stopping
node's flush to the recorder — took up to 3 s on an idle machine) and a 0.5 s participant
announcement period instead of 3 s (a participant that missed a peer's first announcements
found it 3 s later).  The reasons and the measurements are in the XML file itself.

:func:`apply` puts it into an environment (``os.environ`` of a front end before it
initialises rclpy, the environment of each node process it starts, a launch file's nodes).
A profile the user set (``FASTRTPS_DEFAULT_PROFILES_FILE``, read by Fast DDS 2.x, or
``FASTDDS_DEFAULT_PROFILES_FILE``, Fast DDS 3.x) is left alone.  Other middlewares ignore
both variables.
"""
from __future__ import annotations

import os
from collections.abc import MutableMapping
from pathlib import Path

PROFILE = Path(__file__).with_name('fastdds_profile.xml')
ENV_VARS = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')


def apply(env: MutableMapping[str, str] | None = None) -> MutableMapping[str, str]:
    """Point ``env`` (default ``os.environ``) at :data:`PROFILE` unless it names a profile."""
    env = os.environ if env is None else env
    if not any(env.get(v) for v in ENV_VARS) and PROFILE.is_file():
        for v in ENV_VARS:
            env[v] = str(PROFILE)
    return env
