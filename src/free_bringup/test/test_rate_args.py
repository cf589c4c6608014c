"""``--rate 0`` / ``inf`` / ``nan`` are refused with one line (never silently ignored or taken
as-is) by ``play``, ``export`` and ``experiment``."""
import subprocess
import sys

import numpy as np
import pytest
from free_analysis.bag import synth as sb


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    d = tmp_path_factory.mktemp('rate') / 'bag'
    t = 1.0 + np.arange(20) / 100.0
    sb.write_series_bag(d, rotation=(t, np.zeros(20)))
    return str(d)


@pytest.mark.parametrize('value', ['0', 'inf', 'nan', '-1'])
@pytest.mark.parametrize('tool', ['play', 'export', 'experiment'])
def test_bad_rate_is_one_clear_error(bag, tmp_path, tool, value):
    args = {'play': ['play', bag, '--no-keyboard', '--delay', '0'],
            'export': ['export', bag, '-o', str(tmp_path / 'x.csv')],
            'experiment': ['experiment', 'fig6.16', '--out', str(tmp_path / 'run')]}[tool]
    r = subprocess.run([sys.executable, '-m', 'free_bringup.cli', *args, f'--rate={value}'], capture_output=True,
                       text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    errors = [ln for ln in r.stderr.splitlines() if 'error' in ln]
    assert len(errors) == 1 and '--rate' in errors[0] and 'finite number > 0' in errors[0], r.stderr
    assert 'Traceback' not in r.stderr and not (tmp_path / 'run').exists()
