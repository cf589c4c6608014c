"""Run a node executable with its hot-loop thread observed (used by bench/profile_controller.py).

    python bench/_profiled_node.py <installed executable> --ros-args ...

Environment: ``FREE_PROFILE_DIR`` (required) gets ``hotloop.json`` (the loop thread's
native id at start; at stop its CPU seconds and loop iterations) and, with
``FREE_PROFILE_CPROFILE=1``, ``hotloop.pstats`` (cProfile of the loop thread only: the
thread that runs the node's per-sample work).  The node itself is unchanged: the wrapper
patches :meth:`free_common.hot_loop.HotLoop._run` in this process, then runs the
executable as ``__main__``.  A bench tool, not used by the nodes.
"""
from __future__ import annotations

import cProfile
import json
import os
import runpy
import sys
import threading
import time
from pathlib import Path


def _install(out: Path, profile: bool) -> None:
    from free_common import hot_loop
    orig = hot_loop.HotLoop._run

    def _run(self, fn, args):
        info = {'name': self.name, 'native_id': threading.get_native_id(), 'pid': os.getpid()}
        (out / f'{self.name}.start.json').write_text(json.dumps(info))
        # CPU time of this thread, not wall time: on a loaded machine wall time is mostly preemption
        prof = cProfile.Profile(time.thread_time_ns, 1e-9) if profile else None
        t0 = time.thread_time()
        if prof is not None:
            prof.enable()
        try:
            orig(self, fn, args)
        finally:
            if prof is not None:
                prof.disable()
                prof.dump_stats(str(out / f'{self.name}.pstats'))
            info['thread_cpu_s'] = time.thread_time() - t0
            (out / f'{self.name}.json').write_text(json.dumps(info))

    hot_loop.HotLoop._run = _run


def main() -> None:
    out = Path(os.environ['FREE_PROFILE_DIR'])
    out.mkdir(parents=True, exist_ok=True)
    _install(out, os.environ.get('FREE_PROFILE_CPROFILE') == '1')
    exe = sys.argv[1]
    sys.argv = sys.argv[1:]
    runpy.run_path(exe, run_name='__main__')


if __name__ == '__main__':
    main()
