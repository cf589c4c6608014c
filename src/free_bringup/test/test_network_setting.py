"""The network setting on the front ends (no graph is started): config section, link guard, refusals."""
import pytest

from free_bringup.graph.config import LINK_DEFAULTS, LaunchError, arm_link_guard, check_config
from free_common.network import Reach


def test_graph_config_network_section_is_checked():
    check_config({'network': {'peers': ['10.2.0.1'], 'domain': 4}})
    with pytest.raises(LaunchError, match="network unknown key 'rnage'"):
        check_config({'network': {'rnage': 'subnet'}})


def test_link_guard_is_armed_only_beyond_localhost_and_never_over_the_config():
    cfg = {'controller': {'operator_timeout': 3.0}}
    assert arm_link_guard(cfg, Reach('localhost')) == '' and cfg == {'controller': {'operator_timeout': 3.0}}
    line = arm_link_guard(cfg, Reach('peers', ('10.0.0.2',)))
    assert cfg['controller'] == {'operator_timeout': 3.0, 'command_max_age': LINK_DEFAULTS['command_max_age']}
    assert 'no operator heartbeat for 3 s → vent' in line


@pytest.mark.parametrize('front', ['launch', 'experiment'])
def test_front_ends_refuse_a_bad_network_setting_before_starting_anything(front, capsys, monkeypatch, tmp_path):
    from free_bringup import cli
    monkeypatch.delenv('ROS_STATIC_PEERS', raising=False)
    args = ['launch', 'sim'] if front == 'launch' else ['experiment', 'fig6.16']
    assert cli.main(args + ['--out', str(tmp_path / 'run'), '--peers', 'no such host!']) == 2
    err = capsys.readouterr().err
    assert 'neither an IP address nor a host name' in err and 'Traceback' not in err
    assert not (tmp_path / 'run').exists()
