"""The launch/*.launch.py files and ``./free launch`` start the same graph.

Without launch_ros (CI, wheel-only installs) this still checks that each launch file goes
through ``launch_support`` for its graph and that the ``launch_ros`` Node arguments it
would build (name, namespace, parameters, remaps) are the ones the process launcher puts
on each node's command line and params file.  Running them under the real ``ros2 launch``
needs a full ROS 2 install (checked by hand with launch 3.4 / launch_ros 0.26: runs,
records into a fresh runs/<graph>-<time>, exits 1 when a required node dies).
"""
import importlib.util
from pathlib import Path

import pytest
import yaml

from free_bringup.graph import launch_support, launcher

LAUNCH_DIR = Path(__file__).resolve().parents[1] / 'launch'
CONFIGS = {'sim': None, 'rig': 'rig_simulated', 'module': 'rig_simulated'}


def _load(path):
    spec = importlib.util.spec_from_file_location(path.stem.replace('.', '_'), path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_there_is_a_launch_file_per_graph():
    assert sorted(p.name for p in LAUNCH_DIR.glob('*.launch.py')) == sorted(f'{g}.launch.py' for g in CONFIGS)


@pytest.mark.parametrize('graph', sorted(CONFIGS))
def test_launch_file_builds_the_launchers_nodes(graph, tmp_path, monkeypatch):
    mod = _load(LAUNCH_DIR / f'{graph}.launch.py')
    assert mod.GRAPH == graph and mod.generate_for is launch_support.generate_for
    monkeypatch.setattr(launcher, 'find_executable', lambda pkg, exe: f'/lib/{pkg}/{exe}')
    out = tmp_path / 'run'
    cfg, run_dir, specs = launch_support.specs_for(graph, config=CONFIGS[graph] or '', out=str(out))
    _, run_dir2, specs2 = launcher.plan(graph, CONFIGS[graph], [], out)
    assert run_dir == run_dir2 == out.resolve()
    assert [(s.package, s.executable) for s in specs] == [(s.package, s.executable) for s in specs2]
    for s, s2 in zip(specs, specs2):
        kw = launch_support.node_kwargs(s)
        cmd = launcher.command_for(s2, tmp_path / 'params')
        assert cmd[0] == f'/lib/{kw["package"]}/{kw["executable"]}'
        assert f'__node:={kw["name"]}' in cmd
        assert (f'__ns:={kw["namespace"]}' in cmd) == bool(kw['namespace'])
        for src, dst in kw['remappings']:
            assert f'{src}:={dst}' in cmd
        pfile = cmd[cmd.index('--params-file') + 1] if '--params-file' in cmd else None
        on_cmd = yaml.safe_load(open(pfile))[s2.fq_name]['ros__parameters'] if pfile else {}
        if 'port' in on_cmd:            # rig_simulated: a unique pty path per plan ('port: auto')
            on_cmd.pop('port'), kw['parameters'][0].pop('port', None)
            on_cmd.pop('link_path', None), kw['parameters'][0].pop('link_path', None)
        elif 'link_path' in on_cmd:
            on_cmd.pop('link_path'), kw['parameters'][0].pop('link_path', None)
        assert kw['parameters'] == [on_cmd]
    if cfg.get('record', True):
        assert specs[-1].executable == 'recorder'
        assert specs[-1].parameters['bag_path'] == str(out.resolve() / 'bag')


def test_default_run_directory_is_fresh_and_sim_runs_unpaused(tmp_path, monkeypatch):
    """`ros2 launch free_bringup sim.launch.py` twice used to reuse runs/launch (the recorder died)."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv('FREE_ROOT', raising=False)     # `ros2 launch` in a sourced workspace: ./runs
    cfg, run_dir, specs = launch_support.specs_for('sim')
    assert run_dir.parent == (tmp_path / 'runs').resolve() and run_dir.name.startswith('sim-')
    monkeypatch.setenv('FREE_ROOT', str(tmp_path / 'checkout'))   # through ./free: the checkout's runs/
    _, in_checkout, _ = launch_support.specs_for('sim')
    assert in_checkout.parent == (tmp_path / 'checkout' / 'runs').resolve()
    sim = [s for s in specs if s.executable == 'simulator'][0]
    assert sim.parameters['clock_mode'] == 'realtime' and sim.parameters['start_paused'] is False
    _, _, paused = launch_support.specs_for('sim', paused='true')
    assert [s for s in paused if s.executable == 'simulator'][0].parameters['start_paused'] is True
    _, _, norec = launch_support.specs_for('sim', record='false')
    assert 'recorder' not in [s.executable for s in norec]
