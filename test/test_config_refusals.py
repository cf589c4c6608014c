"""A setting the bench does not have is refused, never silently ignored (real processes).

rclpy (like rclcpp) drops a start-up override of a parameter the node never declares
without a word: ``ros2 run free_control controller --ros-args -p kpp:=3`` would run with
the default ``kp``.  The bench's nodes refuse such overrides at start (exit code 2, one
line naming the parameter and the closest declared one), and the front ends say so
instead of "graph running".  Graph-level typos and malformed configs are refused before any
node starts (``src/free_bringup/test/test_bad_files.py``).

Also here: ``./free`` tools take paths relative to the directory they are called from.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.system
ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, '-m', 'free_bringup.cli']


def test_node_refuses_a_parameter_it_does_not_have(ros_domain):
    """The node alone, the way ``ros2 run`` starts it: ``-p kpp:=3`` (typo of ``kp``)."""
    r = subprocess.run(CLI + ['run', 'free_control', 'controller', '--ros-args', '-p', 'kpp:=3.0',
                              '-p', 'use_sim_time:=false'], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    line = [ln for ln in r.stderr.splitlines() if 'configuration error' in ln]
    assert len(line) == 1, r.stderr
    assert "has no parameter 'kpp' (did you mean 'kp'?)" in line[0], line[0]
    assert 'Traceback' not in r.stderr
    # a declared parameter (and rclpy's own use_sim_time) is accepted: the node runs until stopped
    p = subprocess.Popen(CLI + ['run', 'free_control', 'controller', '--ros-args', '-p', 'kp:=3.0'],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        with pytest.raises(subprocess.TimeoutExpired):
            p.wait(8)
    finally:
        p.terminate()
        out = p.communicate(timeout=20)[0]
    assert 'configuration error' not in out, out


def _config_with(tmp_path, section, param, value) -> str:
    """The shipped sim config with ``section.param: value`` added (a config file's node
    sections reach the nodes unchecked: the node itself refuses what it does not have;
    ``--set`` is checked before start, test/test_set_checked.py)."""
    import yaml
    cfg = yaml.safe_load((ROOT / 'src/free_bringup/config/sim.yaml').read_text()) or {}
    cfg.setdefault(section, {})[param] = value
    path = tmp_path / 'with_typo.yaml'
    path.write_text(yaml.safe_dump(cfg))
    return str(path)


def test_launch_says_which_parameter_instead_of_graph_running(ros_domain, tmp_path):
    r = subprocess.run(CLI + ['launch', 'sim', '--out', str(tmp_path / 'run'),
                              '--config', _config_with(tmp_path, 'controller', 'bogus_param', 1)],
                       capture_output=True, text=True, timeout=120)
    text = r.stdout + r.stderr
    assert r.returncode == 1, text
    assert "/free0/controller has no parameter 'bogus_param'" in text, text
    assert 'graph running' not in text, text
    assert 'Traceback' not in text


def test_composed_experiment_names_the_node_and_parameter(ros_domain, tmp_path):
    """The composed lockstep process hosts three nodes; the one with the unknown parameter is named."""
    r = subprocess.run(CLI + ['experiment', 'fig6.16', '--no-report', '--out', str(tmp_path / 'run'),
                              '--config', _config_with(tmp_path, 'simulator', 'step_ratee', 1000)],
                       capture_output=True, text=True, timeout=180)
    text = r.stdout + r.stderr
    assert r.returncode != 0, text
    assert "/free0/simulator has no parameter 'step_ratee' (did you mean 'step_rate'?)" in text, text
    assert 'Traceback' not in text


def test_tools_take_paths_relative_to_the_callers_directory(tmp_path):
    from free_analysis.bag import synth as sb
    run = sb.simulate_closed_loop(setpoints_deg=(30.0,), hold=0.4)
    sb.write_run_bag(tmp_path / 'mybag', run, metadata=sb.run_metadata(setpoints_deg=(30.0,), hold=0.4))
    env = dict(os.environ)
    r = subprocess.run([str(ROOT / 'free'), 'info', 'mybag'], cwd=tmp_path, capture_output=True, text=True,
                       timeout=180, env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    assert 'free0/rotation' in r.stdout, r.stdout
    r = subprocess.run([str(ROOT / 'free'), 'export', 'mybag', '-o', 'out.csv'], cwd=tmp_path,
                       capture_output=True, text=True, timeout=180, env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / 'out.csv').stat().st_size > 0
