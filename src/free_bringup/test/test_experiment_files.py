"""Users' experiment and parameter files, checked before anything starts (no ROS graph).

Each bad file gives exactly one stderr line naming the file, the line (found here by
searching the file's own text, not from the loader) and the key; exit status 2; and the
graph is never started (the runner's run_experiment and GraphRunner are replaced by
functions that fail the test if called).
"""
import math
import textwrap

import numpy as np
import pytest

from free_bringup.experiment import runner, schema
from free_bringup.experiment.config import load_experiments
from free_bringup.experiment.schedules import from_config

PSI = 6894.757293168

GOOD_PARAMS = """\
parameter_sets:
  mine:
    winding_angle_deg: -35.0
    length: 0.10
    radius: 0.006
    k_e: 14000.0
    k_t: 0.07
    c_e: 0.3
    c_t: 4.0e-5
    regulator_time_constant: 0.02
"""

GOOD_EXP = """\
wp:
  kind: trajectory
  params_set: mine
  waypoints: [[1.0, 30.0], [2.5, 60.0], [4.0, 20.0]]
  controller: {kp: 10000.0, ki: 90000.0}
"""


@pytest.fixture
def nothing_starts(monkeypatch):
    def boom(*a, **k):
        raise AssertionError('a graph was started')
    monkeypatch.setattr(runner, 'run_experiment', boom)
    monkeypatch.setattr(runner, 'GraphRunner', boom)
    monkeypatch.setattr(runner, 'Orchestrator', boom)


def _line_of(text: str, needle: str) -> int:
    return next(i for i, ln in enumerate(text.splitlines(), 1) if needle in ln)


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize('label, text, needle, key', [
    ('unknown key', GOOD_EXP + '  hodl: 2.0\n', 'hodl', 'wp.hodl'),
    ('wrong type', GOOD_EXP.replace('[2.5, 60.0]', '[2.5, sixty]'), 'sixty', 'wp.waypoints[1]'),
    ('out of range', GOOD_EXP + '  rate: 1.0e6\n', 'rate:', 'wp.rate'),
    ('times not increasing', GOOD_EXP.replace('[2.5, 60.0]', '[0.5, 60.0]'), 'waypoints', 'wp.waypoints[1]'),
    ('missing parameter set', GOOD_EXP.replace('params_set: mine', 'params_set: nosuch'), 'nosuch',
     'wp.params_set'),
    ('excitation above p_max', textwrap.dedent("""\
        ex:
          kind: excitation
          signal: chirp
          duration: 5.0
          p_max_psi: 6.0
          offset_psi: 4.0
          amplitude_psi: 3.0
          f_min_hz: 0.5
          f_max_hz: 5.0
        """), 'amplitude_psi', 'ex.amplitude_psi'),
])
def test_bad_experiment_file_is_one_line_exit_2_nothing_started(tmp_path, capsys, nothing_starts,
                                                                 label, text, needle, key):
    f = tmp_path / 'my.yaml'
    f.write_text(text)
    argv = [str(f)] + ([] if 'parameter set' in label else ['--params', _params(tmp_path)])
    assert runner.main(argv) == 2, label
    line = _one_line(capsys)
    assert f'{f}:{_line_of(text, needle)}:' in line and key in line, line


def test_bad_parameter_file_is_one_line_exit_2_nothing_started(tmp_path, capsys, nothing_starts):
    exp = tmp_path / 'my.yaml'
    exp.write_text(GOOD_EXP)
    cases = {   # a slip of units or sign -> the key's line
        'winding_angle: 40.0': ('winding_angle_deg: -35.0', 'winding_angle: 40.0', 'winding_angle_deg'),
        'length: 12.0': ('length: 0.10', 'length: 12.0', 'mine.length'),
        'rotation_with_pressure': ('c_t: 4.0e-5', 'c_t: 4.0e-5\n    rotation_with_pressure: negative',
                                   'mine.winding_angle_deg'),
        'k_t: -0.07': ('k_t: 0.07', 'k_t: -0.07', 'mine.k_t'),
        'stiffnes': ('k_t: 0.07', 'k_t: 0.07\n    stiffnes: 1.0', 'mine.stiffnes'),
    }
    for needle, (old, new, key) in cases.items():
        text = GOOD_PARAMS.replace(old, new)
        p = tmp_path / 'mine.yaml'
        p.write_text(text)
        assert runner.main([str(exp), '--params', str(p)]) == 2, needle
        line = _one_line(capsys)
        want = 'winding_angle_deg' if needle == 'rotation_with_pressure' else needle
        assert f'{p}:{_line_of(text, want)}:' in line and key in line, line
    # a missing stiffness: the set's line names it
    p.write_text(GOOD_PARAMS.replace('    k_e: 14000.0\n', ''))
    assert runner.main([str(exp), '--params', str(p)]) == 2
    line = _one_line(capsys)
    assert f'{p}:{_line_of(GOOD_PARAMS, "mine:")}:' in line and 'k_e' in line, line


def test_hostile_yaml_is_refused_in_one_line(tmp_path, capsys, nothing_starts):
    bomb = 'a: &a [x, x, x, x, x, x, x, x, x, x]\n' + ''.join(
        f'{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n'
        for p, c in zip('abcdefg', 'bcdefgh'))
    for text in (bomb, 'wp: {kind: steps\n', 'wp:\n  kind: steps\nwp:\n  kind: steps\n',
                 'wp:\n  kind: steps\n  setpoints_deg: [.nan]\n'):
        f = tmp_path / 'h.yaml'
        f.write_text(text)
        assert runner.main([str(f), '--check']) == 2, text
        assert str(f) in _one_line(capsys)


def test_check_validates_only(tmp_path, capsys, nothing_starts):
    f = tmp_path / 'my.yaml'
    f.write_text(GOOD_EXP + 'second:\n  kind: steps\n  setpoints_deg: [10.0]\n')
    assert runner.main([f'{f}:wp', '--check', '--params', _params(tmp_path)]) == 0
    assert 'OK' in capsys.readouterr().out
    assert runner.main([str(f), '--params', _params(tmp_path)]) == 2     # two experiments: which one?
    assert 'wp, second' in _one_line(capsys)


def test_shipped_experiments_pass_the_schema():
    table = load_experiments()
    assert {'fig6_16', 'fig6_17', 'fig6_18', 'sweep'} <= set(table)
    for name, entry in table.items():
        assert from_config(name, entry).duration > 0


def test_waypoint_trajectory_goes_through_the_users_points():
    """The controller's reference (free_control's CubicTrajectory, fed the experiment's
    command as the controller is) passes through every waypoint at its time."""
    from free_control.trajectory import CubicTrajectory
    table = schema.check_file('my.yaml', text=GOOD_EXP)
    exp = from_config('wp', table['wp'])
    assert len(exp.commands) == 1 and exp.commands[0].start == 0.0
    traj = CubicTrajectory(exp.commands[0].waypoints, t0=0.0, phi0=0.0)
    for t, deg in [(1.0, 30.0), (2.5, 60.0), (4.0, 20.0)]:
        assert traj.sample(t)[0] == pytest.approx(math.radians(deg), abs=1e-12)
    assert exp.duration == pytest.approx(4.0 + 1.0)   # default hold after the last waypoint


@pytest.mark.parametrize('signal', ['chirp', 'multisine', 'prbs'])
def test_excitation_stays_in_its_band_and_under_p_max(signal):
    text = textwrap.dedent(f"""\
        ex:
          kind: excitation
          signal: {signal}
          duration: 20.0
          rate: 200.0
          p_max_psi: 6.0
          offset_psi: 3.0
          amplitude_psi: 2.0
          f_min_hz: 0.5
          f_max_hz: 5.0
        """)
    exp = from_config('ex', schema.check_file('e.yaml', text=text)['ex'])
    assert exp.open_loop
    t = np.array([x for x, _ in exp.pressure_schedule])
    p = np.array([y for _, y in exp.pressure_schedule]) / PSI
    sig = p[(t >= 1.0) & (t < 21.0)]              # after the 1 s settle at the offset
    assert sig.min() >= 1.0 - 1e-9 and sig.max() <= 5.0 + 1e-9 and exp.p_top <= 6.0 * PSI
    assert sig.max() - sig.min() > 3.0             # it uses the amplitude it was given
    spec = np.abs(np.fft.rfft(sig - sig.mean())) ** 2
    f = np.fft.rfftfreq(sig.size, 1 / 200.0)
    if signal == 'prbs':
        # bits of 1/(2 f_max) = 0.1 s: a sinc² spectrum whose main lobe (to the 10 Hz bit rate)
        # holds ∫₀¹ sinc²(x) dx / ∫₀^∞ = 0.4514 / 0.5 = 90 % of the power
        band = f <= 10.0
    else:
        band = (f >= 0.4) & (f <= 5.2)
    assert spec[band].sum() / spec.sum() > 0.85, signal


def test_pressure_program_levels():
    text = 'pp:\n  kind: pressure_program\n  points: [[0.0, 0.0], [1.0, 2.5], [3.0, 1.0]]\n  hold: 2.0\n'
    exp = from_config('pp', schema.check_file('p.yaml', text=text)['pp'])
    assert exp.pressure_schedule == [(0.0, 0.0), (1.0, pytest.approx(2.5 * PSI)), (3.0, pytest.approx(PSI))]
    assert exp.duration == pytest.approx(5.0) and exp.open_loop


def _params(tmp_path) -> str:
    p = tmp_path / 'mine.yaml'
    p.write_text(GOOD_PARAMS)
    return str(p)
