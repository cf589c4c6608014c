"""The packages' layering, read from their installed code (``src/<pkg>/<pkg>/**.py``).

* ``free_analysis`` imports no rclpy (nor any ROS message package), at any depth: a lab opens
  bags on a laptop with only its Python dependencies.
* ``free_drivers`` imports no ``free_sim``: the rig's drivers do not depend on the simulator
  (stand-ins that need physics plug in from free_sim).
* Every device's protocol module in ``free_drivers`` is plain Python; its node is the adapter.
* Packages depend on each other in one direction only, and no module imports itself through
  others (no import circles, counting imports inside functions too).
"""
from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / 'src'
PACKAGES = sorted(p.name for p in SRC.iterdir() if (p / 'package.xml').exists())

# which free_* packages each package may import (the layering; anything else is a defect)
ALLOWED = {
    'free_common': set(),
    'free_sim': {'free_common', 'free_drivers'},
    'free_control': {'free_common', 'free_sim'},
    'free_drivers': {'free_common'},
    'free_vision': {'free_common', 'free_analysis'},   # ./free track writes its bag with free_analysis.bag
    'free_analysis': {'free_common', 'free_sim', 'free_control'},
    'free_continuum': {'free_common', 'free_sim'},
    'free_recording': {'free_common', 'free_analysis'},
    'free_bringup': {'free_common', 'free_sim', 'free_control', 'free_drivers', 'free_vision', 'free_analysis',
                     'free_continuum',
                     'free_recording'},
    'free_console': {'free_common', 'free_analysis', 'free_bringup'},
}
ROS_PREFIXES = ('rclpy', 'rcl_', 'rosidl', 'launch', 'ament_index')
ROS_SUFFIXES = ('_msgs', '_srvs', '_interfaces')
PROTOCOLS = ['razor/protocol.py', 'bno055/protocol.py', 'vmu931/protocol.py', 'arduino/protocol.py',
             'module/motions.py', 'regulator/daq.py', 'regulator/logic.py', 'regulator/scaling.py',
             'regulator/smoothing.py', 'serial_link.py', 'line_framer.py', 'gyro_bias.py', 'device_clock.py']


def _module_name(path: Path) -> str:
    rel = path.relative_to(SRC).parts[1:]
    name = '.'.join(rel)[:-3]
    return name[:-len('.__init__')] if name.endswith('.__init__') else name


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in (SRC / pkg / pkg).rglob('*.py')}


def _imports(path: Path) -> list[str]:
    """Every absolute module an ``import`` / ``from … import`` names in ``path`` (at any depth),
    with ``from a.b import c`` counted as ``a.b.c`` too (c may be a module)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f'{path}: relative import (the project imports absolutely)'
            out.append(node.module)
            out += [f'{node.module}.{a.name}' for a in node.names]
    return out


def _is_ros(name: str) -> bool:
    top = name.split('.')[0]
    return top.startswith(ROS_PREFIXES) or top.endswith(ROS_SUFFIXES)


def test_the_layering_table_names_every_package():
    assert set(ALLOWED) == set(PACKAGES)


@pytest.mark.parametrize('pkg', PACKAGES)
def test_package_imports_only_the_packages_below_it(pkg):
    bad = sorted({f'{_module_name(p)} imports {m}' for p in (SRC / pkg / pkg).rglob('*.py') for m in _imports(p)
                  if m.startswith('free_') and m.split('.')[0] not in ALLOWED[pkg] | {pkg}})
    assert not bad, f'{pkg} reaches above its layer:\n  ' + '\n  '.join(bad)


def test_free_analysis_imports_no_ros_in_its_source():
    bad = sorted({f'{_module_name(p)} imports {m}' for p in (SRC / 'free_analysis' / 'free_analysis').rglob('*.py')
                  for m in _imports(p) if _is_ros(m)})
    assert not bad, '\n'.join(bad)


def test_free_drivers_does_not_import_the_simulator():
    bad = sorted({f'{_module_name(p)} imports {m}' for p in (SRC / 'free_drivers' / 'free_drivers').rglob('*.py')
                  for m in _imports(p) if m.split('.')[0] == 'free_sim'})
    assert not bad, '\n'.join(bad)


@pytest.mark.parametrize('rel', PROTOCOLS)
def test_device_protocols_are_plain_python(rel):
    path = SRC / 'free_drivers' / 'free_drivers' / rel
    assert path.exists(), f'{rel} moved: update PROTOCOLS'
    assert not [m for m in _imports(path) if _is_ros(m)]


def test_each_device_has_its_protocol_and_its_node():
    root = SRC / 'free_drivers' / 'free_drivers'
    for dev in ('razor', 'bno055', 'vmu931', 'arduino', 'module', 'regulator'):
        files = {p.name for p in (root / dev).glob('*.py')}
        assert 'node.py' in files and len(files - {'node.py', '__init__.py'}) >= 1, (dev, files)
        node_imports = _imports(root / dev / 'node.py')
        assert any(_is_ros(m) or m in ('free_drivers.imu_node', 'free_common.node_main') for m in node_imports), \
            f'{dev}/node.py is no ROS node'


def test_no_import_circles():
    """Tarjan's strongly connected components over module -> module imports (lazy ones too)."""
    mods = _modules()
    graph = {m: sorted({i for i in _imports(p) if i in mods and i != m}) for m, p in mods.items()}
    index, low, stack, on, cycles, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            # a package's __init__ importing its own submodules is not a circle
            if len(comp) > 1 and not all(c.startswith(min(comp, key=len) + '.') or c == min(comp, key=len)
                                         for c in comp):
                cycles.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in graph:
        if v not in index:
            visit(v)
    assert not cycles, 'import circles:\n  ' + '\n  '.join(' <-> '.join(c) for c in cycles)


def test_free_analysis_works_in_a_python_without_ros(tmp_path):
    """Every free_analysis module imports, and a bag is written, read and reported, in a Python
    where rclpy and every ROS message package are unimportable."""
    script = textwrap.dedent(f'''
        import importlib, importlib.abc, pkgutil, sys
        ROS = {ROS_PREFIXES!r}, {ROS_SUFFIXES!r}

        class NoRos(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                top = name.split('.')[0]
                if top.startswith(ROS[0]) or top.endswith(ROS[1]):
                    raise ImportError(f'{{name}} is not installed here (no ROS on this laptop)')
                return None

        sys.meta_path.insert(0, NoRos())
        import free_analysis
        names = [m.name for m in pkgutil.walk_packages(free_analysis.__path__, 'free_analysis.')]
        for n in names:
            importlib.import_module(n)
        from free_analysis.bag import synth
        from free_analysis.report import report_run
        run = synth.simulate_closed_loop(setpoints_deg=(30.0,), hold=1.0, kp=10342.0, ki=94803.0)
        meta = synth.run_metadata(setpoints_deg=(30.0,), hold=1.0)
        synth.write_run_bag({str(tmp_path / 'bag')!r}, run, metadata=meta, commands=synth.commands_of(meta))
        m = report_run({str(tmp_path)!r}, plot=True)
        tops = set(k.split('.')[0] for k in sys.modules)
        loaded = sorted(k for k in tops if k.startswith(ROS[0]) or k.endswith(ROS[1]))
        print(len(names), 'modules;', len(m['steps']), 'step;', 'ros modules loaded:', loaded)
    ''')
    r = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    assert 'ros modules loaded: []' in r.stdout and ' 1 step;' in r.stdout, r.stdout
    assert int(r.stdout.split()[0]) >= 20
    assert (tmp_path / 'metrics.json').exists() and (tmp_path / 'plot.png').stat().st_size > 10_000
