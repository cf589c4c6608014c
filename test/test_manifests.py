"""package.xml declares what the code imports (a small rosdep-style check).

For each ``src/<pkg>``: every top-level module imported by its installed code
(``<pkg>/<pkg>/**.py`` and ``launch/*.py``) must be the package itself, the standard
library, or a dependency in ``package.xml`` (``exec_depend`` / ``depend``), so that
``rosdep install --from-paths src`` on a clean Jazzy machine installs everything.  ROS
packages are recognised by name (``rclpy``, ``launch``, ``launch_ros``, ``ament_index_python``,
``*_msgs``, ``*_srvs``, ``*_interfaces``, the project's ``free_*``); third-party Python
modules map to rosdep keys in :data:`PY_KEYS` (a new one fails here until it is mapped).
"""
import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / 'src'
PACKAGES = sorted(p.name for p in SRC.iterdir() if (p / 'package.xml').exists())

# import name -> rosdep key (pip-only packages use rosdep's "-pip" key convention)
PY_KEYS = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'yaml': 'python3-yaml',
           'matplotlib': 'python3-matplotlib', 'serial': 'python3-serial', 'control': 'python3-control',
           'rosbags': 'python3-rosbags-pip', 'mcap': 'python3-mcap-pip', 'nidaqmx': 'python3-nidaqmx-pip',
           'lz4': 'python3-lz4', 'ruamel': 'python3-ruamel.yaml', 'cv2': 'python3-opencv',
           'nicegui': 'python3-nicegui-pip', 'fastapi': 'python3-fastapi', 'uvicorn': 'python3-uvicorn',
           'backports': 'python3-rosbags-pip',   # backports.zstd: installed by rosbags (its requirement)
           'dask': 'python3-dask', 'distributed': 'python3-distributed'}
STDLIB_3_14 = {'compression'}    # compression.zstd, the fallback where backports.zstd is absent
ROS_NAMES = {'rclpy', 'launch', 'launch_ros', 'ament_index_python', 'rosidl_runtime_py'}


def _is_ros(name):
    return name in ROS_NAMES or name.endswith(('_msgs', '_srvs', '_interfaces')) or name.startswith('free_')


def imports_of(pkg_dir: Path, pkg: str) -> dict:
    """{top-level module: first file importing it} of the package's installed code."""
    files = list((pkg_dir / pkg).rglob('*.py')) + list((pkg_dir / 'launch').glob('*.py'))
    found = {}
    for f in files:
        tree = ast.parse(f.read_text(), str(f))
        optional = set()   # imports in the body of `try: ... except ImportError:` are optional
        for node in ast.walk(tree):
            if isinstance(node, ast.Try) and any(
                    isinstance(h.type, ast.Name) and h.type.id in ('ImportError', 'ModuleNotFoundError')
                    for h in node.handlers):
                optional.update(id(n) for stmt in node.body for n in ast.walk(stmt))
        for node in ast.walk(tree):
            if id(node) in optional:
                continue
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for n in names:
                found.setdefault(n.split('.')[0], f.relative_to(SRC))
    return found


def declared(pkg_dir: Path) -> set:
    root = ET.parse(pkg_dir / 'package.xml').getroot()
    return {e.text.strip() for tag in ('depend', 'exec_depend') for e in root.iter(tag)}


def test_every_package_is_checked():
    assert set(PACKAGES) >= {'free_common', 'free_sim', 'free_control', 'free_drivers', 'free_bringup'}


@pytest.mark.parametrize('pkg', PACKAGES)
def test_package_xml_declares_every_import(pkg):
    pkg_dir = SRC / pkg
    deps = declared(pkg_dir)
    missing = []
    for mod, where in sorted(imports_of(pkg_dir, pkg).items()):
        if mod == pkg or mod in sys.stdlib_module_names or mod in STDLIB_3_14 or mod == '__future__':
            continue
        if _is_ros(mod):
            key = mod
        elif mod in PY_KEYS:
            key = PY_KEYS[mod]
        else:
            missing.append(f'{mod} (imported in {where}): no rosdep key known — add it to PY_KEYS')
            continue
        if key not in deps:
            missing.append(f'{key} (import {mod} in {where})')
    assert not missing, f'{pkg}/package.xml lacks:\n  ' + '\n  '.join(missing)
