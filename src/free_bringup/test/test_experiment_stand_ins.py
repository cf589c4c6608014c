"""An experiment may name the simulator stand-ins it is defined with (the thesis's Fig. 6.17
gains on ideal stand-ins); --imu-profile / --regulator still override them (no ROS graph)."""
from types import SimpleNamespace

import pytest

from free_bringup.experiment.config import build_config, load_experiments, resolve
from free_bringup.experiment.schedules import from_config


def _args(**kw):
    return SimpleNamespace(graph=kw.get('graph', 'sim'), clock='lockstep', config=None, rate=None,
                           imu_profile=kw.get('imu_profile'), regulator=kw.get('regulator'), set=[])


def test_thesis_ideal_variant_runs_on_ideal_stand_ins_and_the_default_on_the_default_ones():
    table = load_experiments()
    name, entry = resolve('fig6.17-thesis-ideal', table)
    cfg = build_config(from_config(name, entry), _args())
    assert cfg['simulator']['imu_profile'] == 'ideal' and cfg['simulator']['regulator_profile'] == 'ideal'
    assert cfg['controller']['kp'] == 17237.0 and cfg['controller']['ki'] == 603290.0
    over = build_config(from_config(name, entry), _args(imu_profile='bno055'))
    assert over['simulator']['imu_profile'] == 'bno055'
    name, entry = resolve('fig6.17', table)
    cfg = build_config(from_config(name, entry), _args())
    assert cfg['simulator']['imu_profile'] == 'bno055' and cfg['simulator']['regulator_profile'] == 'enfield_tr'
    assert cfg['controller']['kp'] != 17237.0        # the thesis's gains are unstable at 70° there
    rig = build_config(from_config(*resolve('fig6.17-thesis-ideal', table)), SimpleNamespace(
        graph='rig', clock='realtime', config=None, rate=None, imu_profile=None, regulator=None, set=[]))
    assert 'simulator' not in rig or 'imu_profile' not in rig.get('simulator', {})


@pytest.mark.parametrize('sim, msg', [({'imu': 'ideal'}, 'unknown simulator key'),
                                      ({'imu_profile': 'perfect'}, 'must be one of')])
def test_bad_stand_in_entries_are_refused_with_one_line(sim, msg):
    with pytest.raises(ValueError, match=msg):
        from_config('x', {'kind': 'steps', 'setpoints_deg': [10.0], 'simulator': sim})
