"""Design studies: the same rows serially and on a Dask LocalCluster; designs without equilibrium recorded."""
import csv

import pytest
from free_continuum.study import grid, main, run, write_csv
from free_continuum.tube import InputError


def test_dask_local_cluster_gives_the_serial_rows_bit_for_bit(tmp_path):
    specs = grid([20.0, 40.0, 60.0], [0.8, 1.2], [130.0], ['ogden:mu=0.65e6,alpha=1.2'], levels=3)
    serial = run(specs, workers=0)
    dask = run(specs, workers=2, chunk=2, processes=False)
    assert [r['winding_angle_deg'] for r in dask] == [20.0, 40.0, 60.0] * 2     # grid order kept
    write_csv(tmp_path / 'a.csv', serial)
    write_csv(tmp_path / 'b.csv', dask)
    assert (tmp_path / 'a.csv').read_bytes() == (tmp_path / 'b.csv').read_bytes()
    rows = list(csv.DictReader(open(tmp_path / 'a.csv')))
    assert float(rows[1]['rotation_deg_per_psi']) < 0 < float(rows[2]['elongation_mm_per_psi'])


def test_a_design_without_equilibrium_is_recorded_and_the_study_goes_on(tmp_path):
    """A soft tube with (almost) no fibres balloons before 10 psi (the neo-Hookean tube's limit
    point); the row says so, and the next design, a FREE, still runs."""
    specs = (grid([5.0], [0.2], [130.0], ['neo-hookean:mu=0.05e6'], fibre_ea=1e-6, levels=4)
             + grid([40.0], [0.8], [130.0], ['ogden:mu=0.65e6,alpha=1.2'], levels=4))
    rows = run(specs)
    assert rows[0]['equilibrium'] is False and rows[0]['limit_psi'] != '' and 'no equilibrium' in rows[0]['message']
    assert rows[1]['equilibrium'] is True


@pytest.mark.parametrize('argv, text', [
    (['--angles', '10:80:abc'], '--angles'),
    (['--walls', '-1'], 'wall'),
    (['--materials', 'clay:mu=1'], 'material'),
    (['--workers', '-1'], 'workers'),
])
def test_bad_study_input_one_line_exit_2(argv, text, tmp_path, capsys):
    rc = main(argv + ['--out', str(tmp_path / 'x.csv'), '--quiet'])
    err = capsys.readouterr().err
    assert rc == 2 and text in err and len(err.strip().splitlines()) == 1


def test_grid_checks_every_design_before_running():
    with pytest.raises(InputError, match='winding angle'):
        grid([40.0, 90.0], [0.8], [130.0], ['ogden:mu=0.65e6,alpha=1.2'])
