"""``free_bench`` / ``./free``: one command line for the bench.

Each sub-command lives in its own module and exposes ``main(argv) -> int``; this file
only dispatches (modules are imported lazily so ``./free info`` does not pay for rclpy).
"""
import importlib
import sys

from free_common import dds

COMMANDS = {
    # name: (module:function, one-line help)
    'experiment': ('free_bringup.experiment.runner:main', 'run a named experiment (sim or rig), record a bag, report'),
    'launch': ('free_bringup.graph.launcher:main', 'start a node graph (sim, rig, module) as separate processes'),
    'run': ('free_bringup.graph.launcher:run_main', 'run one node: ./free run PKG EXECUTABLE [--ros-args ...] '
            '(like ros2 run)'),
    'report': ('free_analysis.report:main', 're-derive metrics.json and plots from a run directory or bag'),
    'compare': ('free_analysis.compare:main', 'overlay two runs, normalised RMSD (thesis Eq. 6.3)'),
    'validate': ('free_analysis.validate:main', "open-loop model validation against a bag's measured pressure"),
    'info': ('free_analysis.bag.tools:info_main', 'topics, types, counts, duration, run metadata of a bag'),
    'export': ('free_analysis.bag.tools:export_main', 'export topics to CSV on one time base'),
    'recover': ('free_analysis.bag.tools:recover_main', 'make a bag from a killed recorder readable again'),
    'play': ('free_recording.player:main', 'play a bag into a live graph'),
    'identify': ('free_analysis.identify:main',
                 'identify stiffness / damping / regulator parameters from bags'),
    'console': ('free_console.node:cli_main', 'live bench console page (127.0.0.1:8080) beside a graph'),
    'predict': ('free_continuum.predict:main',
                'continuum model of a FREE from geometry + material; predicted k_e, k_t as a parameter file'),
    'study': ('free_continuum.study:main', 'design study over a grid (angle x wall x length x material), on Dask'),
    'track': ('free_vision.track_cli:main',
              'rotation / extension from a video (line on a cap, side view, ArUco) → CSV and bag'),
    'characterize': ('free_bringup.experiment.characterize:main',
                     'SIL: sweep, steps, identify, design, verify -> a parameter file (stages saved, --only STAGE)'),
    'tune': ('free_bringup.experiment.tune:main',
             'root loci, gain search, nonlinear / lockstep-graph checks (Sec. 3.2)'),
}


# run by the ./free shell script itself (see its `case`), not through this module
SHELL_COMMANDS = {
    'test': 'run the test suite: ./free test [pytest args] (colcon build first)',
    'lint': 'ruff check of the whole tree: ./free lint [ruff args]',
    'bench': 'run every bench script, print its figures, keep them (bench/run_all.py)',
}


def _usage() -> str:
    lines = ['usage: ./free <command> [args]   (./free <command> --help: its options)', '', 'commands:']
    lines += [f'  {name:<11} {help_}' for name, (_, help_) in COMMANDS.items()]
    lines += [f'  {name:<11} {help_}' for name, help_ in SHELL_COMMANDS.items()]
    return '\n'.join(lines)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ('-h', '--help', 'help'):
        print(_usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name in SHELL_COMMANDS:
        print(f'{name}: run it through the ./free script (./free {name}): {SHELL_COMMANDS[name]}', file=sys.stderr)
        return 2
    if name not in COMMANDS:
        print(f'unknown command {name!r}\n\n{_usage()}', file=sys.stderr)
        return 2
    target, _ = COMMANDS[name]
    dds.apply()   # before any front end initialises rclpy: the bench's DDS profile (free_common.dds)
    mod_name, func_name = target.split(':')
    func = getattr(importlib.import_module(mod_name), func_name)
    try:
        return int(func(rest) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
