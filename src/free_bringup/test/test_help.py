"""``./free --help`` lists every sub-command; ``./free run --help`` lists every executable.

The lists are read independently of the code that prints them: the sub-commands from the
``free`` shell script's ``case`` and the CLI's table, the executables from the packages'
``setup.py`` (``console_scripts``).
"""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
FREE = ROOT / 'free'


def _shell_commands() -> set[str]:
    return set(re.findall(r'^\s+([a-z]+)\)\s+shift', FREE.read_text(), re.M))


def _setup_scripts() -> set[tuple[str, str]]:
    out = set()
    for setup in (ROOT / 'src').glob('free_*/setup.py'):
        pkg = setup.parent.name
        block = re.search(r"'console_scripts':\s*\[(.*?)\]", setup.read_text(), re.S)
        for name in re.findall(r"'\s*([A-Za-z0-9_]+)\s*=", block.group(1) if block else ''):
            if name != 'free_bench':   # the front end itself
                out.add((pkg, name))
    return out


def _run(*args):
    return subprocess.run([str(FREE), *args], capture_output=True, text=True, timeout=300, cwd=ROOT)


def test_free_help_lists_every_subcommand():
    from free_bringup.cli import COMMANDS
    r = _run('--help')
    assert r.returncode == 0, r.stderr
    listed = {ln.split()[0] for ln in r.stdout.splitlines() if ln.startswith('  ') and ln.split()}
    want = _shell_commands() | set(COMMANDS)
    assert {'test', 'lint', 'bench'} <= want
    assert want <= listed, f'missing from ./free --help: {sorted(want - listed)}'
    for ln in r.stdout.splitlines():     # each with a description
        if ln.startswith('  ') and ln.split()[0] in want:
            assert len(ln.split()) >= 3, ln


def test_free_run_help_lists_and_describes_every_executable():
    r = _run('run', '--help')
    assert r.returncode == 0, r.stderr
    rows = {tuple(ln.split()[:2]): ln.split()[2:] for ln in r.stdout.splitlines()
            if ln.startswith('  free_') and len(ln.split()) >= 2}
    want = _setup_scripts()
    assert len(want) >= 15
    missing = want - set(rows)
    assert not missing, f'missing from ./free run --help: {sorted(missing)}'
    undescribed = [k for k in want if not rows[k]]
    assert not undescribed, f'no description: {undescribed}'
