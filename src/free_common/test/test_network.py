"""The bench's one network setting (free_common.network): flags, graph config, environment."""
import argparse

import pytest

from free_common import network
from free_common.network import NetworkError, resolve


def test_default_is_localhost_only_and_clears_static_peers():
    env = {'ROS_DOMAIN_ID': '7'}
    r = resolve(env=env)
    network.apply(r, env)
    assert env == {'ROS_DOMAIN_ID': '7', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    assert 'localhost only' in r.describe(env) and 'ROS_DOMAIN_ID=7' in r.describe(env)


def test_peers_flag_sets_localhost_range_with_static_peers_and_domain():
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}
    r = resolve(peers='10.0.0.2, rig-pc.lab', domain='12', env=env)
    network.apply(r, env)
    # ROS 2 Jazzy: ROS_STATIC_PEERS is a semicolon-separated list, used with the LOCALHOST range
    assert env == {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_STATIC_PEERS': '10.0.0.2;rig-pc.lab',
                   'ROS_DOMAIN_ID': '12'}
    line = r.describe(env)
    assert '\n' not in line and '10.0.0.2, rig-pc.lab' in line and 'command line' in line


def test_subnet_removes_static_peers():
    env = {'ROS_STATIC_PEERS': '10.0.0.9'}
    network.apply(resolve(network='subnet', env=env), env)
    assert env == {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}


def test_flag_wins_over_config_which_wins_over_environment():
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}
    section = {'peers': ['192.168.5.20'], 'domain': 3}
    assert resolve(section=section, env=env) == network.Reach('peers', ('192.168.5.20',), 3, 'graph config')
    assert resolve(network='localhost', section=section, env=env) == network.Reach('localhost', (), 3, 'command line')
    assert resolve(env=env).mode == 'subnet'
    assert resolve(env={'ROS_STATIC_PEERS': 'a;b'}).peers == ('a', 'b')


@pytest.mark.parametrize('kwargs,needle', [
    ({'peers': '10.0.0.1', 'network': 'subnet'}, 'exclude each other'),
    ({'peers': 'bad host!'}, 'neither an IP address nor a host name'),
    ({'peers': ','}, 'empty'),
    ({'network': 'wan'}, "'localhost' or 'subnet'"),
    ({'domain': '233'}, 'domain must be an integer 0-101'),
    ({'domain': 'x'}, 'domain must be an integer'),
    ({'section': {'peers': ['a'], 'range': 'subnet'}}, 'not both'),
    ({'section': {'peer': ['a']}}, "unknown key 'peer'"),
    ({'section': ['a']}, 'must be a mapping'),
    ({'env': {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'OFF'}}, 'OFF'),
])
def test_unusable_settings_are_one_line_errors(kwargs, needle):
    kwargs.setdefault('env', {})
    with pytest.raises(NetworkError) as exc:
        resolve(**kwargs)
    assert needle in str(exc.value) and '\n' not in str(exc.value)


def test_front_end_flags_and_setup_print_one_line():
    ap = argparse.ArgumentParser()
    network.add_arguments(ap)
    said, env = [], {}
    network.setup(ap.parse_args(['--peers', '10.1.1.1', '--domain', '5']), env=env, say=said.append)
    assert len(said) == 1 and env['ROS_STATIC_PEERS'] == '10.1.1.1' and env['ROS_DOMAIN_ID'] == '5'


def test_rtps_ports_follow_the_spec_mapping():
    # DDS-RTPS 2.2 sec. 9.6.1.1: PB + DG*domain (+ d0/d2 multicast, d1/d3 + PG*participant unicast)
    assert network.rtps_ports(0) == {'discovery_multicast': 7400, 'user_multicast': 7401,
                                     'discovery_unicast': 7410, 'user_unicast': 7411}
    assert network.rtps_ports(42, participant=3)['user_unicast'] == 7400 + 250 * 42 + 11 + 2 * 3
