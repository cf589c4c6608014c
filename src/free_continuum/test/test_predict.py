"""Predicted lumped parameters: the file the simulator reads, its fit, the thesis's identified
stiffnesses, and the CLI's refusals."""
import math

import numpy as np
import pytest
from free_continuum.predict import main, parameter_set, predict, write_parameter_file
from free_continuum.tube import PSI, Design, Material

LATEX = Material(0.65e6, 1.2)


@pytest.fixture(scope='module')
def pred40():
    """Sec. 6.1's 40° FREE as the thesis's FEA models it: the 0.8 mm tube with the Ogden fit
    (Sec. 4.5 fitted μ on the coated tube with this geometry), L = 11 cm."""
    return predict(Design.from_mm_deg(40.0, 4.76, 0.8, 110.0, LATEX), 10 * PSI)


def test_predicted_stiffness_against_the_thesis_identified_40_degree_free(pred40):
    """Thesis Sec. 6.1/6.2 identified, from pressurised sweeps through Eqs. 2.17/2.18 (Fig. 6.8),
    k_e = 16478 N/m and k_t = 0.0862 N·m/rad for its 40° FREEs.  Predicted: k_e 16457 N/m (-0.1 %),
    k_t 0.053 N·m/rad (-38 %; the lumped model cannot follow the continuum's rotation, which grows
    faster than linearly, and the fit trades the top level for the rest).  The same fit on the
    samples' coated walls (1.85 mm) gives 2.5x both: see docs/continuum.md."""
    assert pred40.k_e == pytest.approx(16478.0, rel=0.25)
    assert 0.4 < pred40.k_t / 0.0862 < 1.0
    # pressure stiffening (Sec. 6.1: 'the internal pressure directly affects those values'):
    # the pressurised fit is > 10x the unpressurised 600 N/m, as the thesis found (27x)
    assert pred40.k_e > 10 * 600.0


def test_parameter_file_runs_in_the_lumped_model_and_follows_the_continuum(pred40, tmp_path):
    from free_sim.linear import static_equilibrium
    from free_sim.params import load_parameter_set
    path = tmp_path / 'free.yaml'
    write_parameter_file(str(path), 'mine', parameter_set(pred40, 10 * PSI))
    write_parameter_file(str(path), 'other', parameter_set(pred40, 10 * PSI))   # added beside, not replaced
    prm = load_parameter_set('mine', str(path))
    assert prm.k_e == pytest.approx(pred40.k_e, rel=1e-5) and prm.k_t == pytest.approx(pred40.k_t, rel=1e-5)
    assert prm.winding_angle == pytest.approx(math.radians(40.0)) and prm.radius == pytest.approx(5.56e-3)
    load_parameter_set('other', str(path))
    st = pred40.continuum
    i = int(np.argmin(abs(st.pressure - 5 * PSI)))
    s, phi = static_equilibrium(prm, float(st.pressure[i]))
    assert phi == pytest.approx(st.rotation[i], rel=0.15)       # rotation within 15 % at 5 psi
    assert pred40.rmsd_phi < 0.1


def test_a_file_that_is_not_a_parameter_file_is_not_overwritten(tmp_path, capsys):
    path = tmp_path / 'notes.yaml'
    path.write_text('- a list\n')
    rc, err = _run(['--angle', '40', '--inner-radius', '4.76', '--wall', '0.8', '--length', '110',
                    '--p-max-psi', '3', '--levels', '3', '--params-out', str(path)], capsys)
    assert rc == 2 and 'not a parameter file' in err and len(err.strip().splitlines()) == 1
    assert path.read_text() == '- a list\n'


def _run(argv, capsys):
    try:
        rc = main(argv)
    except SystemExit as exc:       # argparse's own refusals
        rc = exc.code
    return rc, capsys.readouterr().err


@pytest.mark.parametrize('args, text', [
    (['--wall', '-0.8'], 'wall'),
    (['--angle', '95'], 'winding angle'),
    (['--material', 'ogden:mu=0,alpha=1.2'], 'mu'),
    (['--p-max-psi', 'ten'], 'p-max-psi'),
])
def test_cli_bad_input_one_line_exit_2(args, text, capsys):
    opts = {'--angle': '40', '--inner-radius': '4.76', '--wall': '0.8', '--length': '110', '--p-max-psi': '3',
            '--material': 'ogden:mu=0.65e6,alpha=1.2'}
    opts.update(dict(zip(args[::2], args[1::2])))
    rc, err = _run([x for kv in opts.items() for x in kv], capsys)
    assert rc == 2, err
    assert len(err.strip().splitlines()) == 1 and text in err and 'Traceback' not in err
