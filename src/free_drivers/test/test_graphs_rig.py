"""rig / module graph specs from the shipped YAML configs; configs load into the real nodes."""
import copy
import re
from pathlib import Path

import pytest
import yaml

CONFIG = Path(__file__).resolve().parents[2] / 'free_bringup' / 'config'


def cfg(name):
    return yaml.safe_load((CONFIG / name).read_text())


def by_exe(specs):
    return {s.executable: s for s in specs}


def test_graphs_registered():
    from free_bringup.graph.registry import GRAPHS
    from free_bringup.graph.rig import module_graph, rig_graph
    assert GRAPHS['rig'] is rig_graph and GRAPHS['module'] is module_graph


def test_rig_graph_bucknell():
    from free_bringup.graph.rig import rig_graph
    c = cfg('rig_bucknell.yaml')
    specs = rig_graph(c)
    assert [s.executable for s in specs] == ['regulator_driver', 'bno055_imu', 'controller', 'recorder']
    reg, imu, ctl, rec = specs
    assert (reg.package, reg.name, reg.namespace) == ('free_drivers', 'regulator', '')
    assert reg.parameters['autostart'] is True and reg.parameters['channels'] == [0]
    assert reg.parameters['backend'] == 'nidaqmx' and reg.parameters['rig_run'] is True
    assert reg.parameters['ao_channels'] == ['Dev1/ao0', 'Dev1/ao1', 'Dev2/ao0', 'Dev2/ao1']
    assert (imu.package, imu.namespace) == ('free_drivers', '/free0')
    assert imu.parameters['port'] == '/dev/ttyUSB0'
    assert (ctl.package, ctl.executable, ctl.namespace) == ('free_control', 'controller', '/free0')
    assert ctl.parameters == {'use_sim_time': False, 'trigger': 'timer', 'sensor_timeout': 0.5,
                              **(c.get('controller') or {})}
    assert (rec.package, rec.executable) == ('free_recording', 'recorder')
    # the recorder gets the graph's topics (always published) + a regex for the optional ones
    assert set(rec.parameters['topics']) == {f'/free0/{t}' for t in (
        'pressure_cmd', 'pressure', 'imu/data', 'rotation', 'reference', 'controller/state')} | {'/diagnostics'}
    rx = re.compile(rec.parameters['regex'])
    assert rx.search('/free0/rotation_trajectory') and rx.search('/free0/extension')
    assert not rx.search('/free1/rotation_trajectory') and not rx.search('/free0/extension_x')
    assert all(s.required for s in specs)
    c2 = copy.deepcopy(c)
    c2.update(channel=2, record=False)
    c2['imu'] = {'driver': 'vmu931', 'parameters': {'port': '/dev/ttyACM0'}}
    c2['controller'] = {'kp': 1000.0}
    s2 = by_exe(rig_graph(c2))
    assert 'recorder' not in s2 and s2['vmu931_imu'].namespace == '/free2'
    assert s2['regulator_driver'].parameters['channels'] == [2]
    assert s2['controller'].parameters['kp'] == 1000.0


def test_rig_graph_simulated_has_emulator_on_the_drivers_port():
    from free_bringup.graph.rig import rig_graph
    c = cfg('rig_simulated.yaml')
    specs = rig_graph(c)
    assert [s.executable for s in specs] == ['regulator_driver', 'imu_emulator', 'bno055_imu',
                                             'controller', 'recorder']
    s = by_exe(specs)
    assert s['regulator_driver'].parameters['backend'] == 'simulated'
    assert s['regulator_driver'].parameters['rig_run'] is False
    port = s['bno055_imu'].parameters['port']
    assert port != 'auto' and s['imu_emulator'].parameters['link_path'] == port
    assert s['imu_emulator'].parameters['device'] == 'bno055' and s['imu_emulator'].namespace == '/free0'
    assert rig_graph(c)[2].parameters['port'] != port                    # unique per launch


def test_stand_ins_refused_in_a_rig_run():
    from free_bringup.graph.rig import rig_graph
    c = cfg('rig_simulated.yaml')
    c['rig_run'] = True
    with pytest.raises(ValueError, match='emulated IMU'):
        rig_graph(c)
    assert rig_graph(cfg('rig_simulated.yaml'))[0].parameters['rig_run'] is False
    bad = cfg('rig_bucknell.yaml')
    bad['imu']['driver'] = 'labview'
    with pytest.raises(ValueError, match='imu.driver'):
        rig_graph(bad)


def test_module_graph():
    from free_bringup.graph.rig import module_graph
    specs = module_graph(cfg('rig_bucknell.yaml'))
    s = by_exe(specs)
    assert list(s) == ['regulator_driver', 'bno055_imu', 'module_commander', 'recorder']
    topics = set(s['recorder'].parameters['topics'])
    assert {f'/free{c}/{t}' for c in range(4) for t in ('pressure_cmd', 'pressure')} <= topics
    assert {'/module/imu/data', '/module/orientation', '/module/state', '/diagnostics'} <= topics
    assert re.search(s['recorder'].parameters['regex'], '/module/motion')
    own = cfg('rig_bucknell.yaml')
    own['recorder'] = {'topics': ['/free0/pressure']}              # an explicit list wins
    rec = by_exe(module_graph(own))['recorder'].parameters
    assert rec['topics'] == ['/free0/pressure'] and 'regex' not in rec
    assert s['regulator_driver'].parameters['channels'] == [0, 1, 2, 3]
    assert s['bno055_imu'].namespace == '/module' and s['module_commander'].namespace == '/module'
    assert s['module_commander'].parameters['free_channels'] == [0, 1, 2, 3]
    c = cfg('rig_bucknell.yaml')
    c['module']['free_channels'] = [0, 1, 2]
    with pytest.raises(ValueError):
        module_graph(c)


@pytest.mark.parametrize('config', ['rig_bucknell.yaml', 'rig_simulated.yaml'])
def test_config_parameters_load_into_the_real_nodes(rclpy_context, config):
    """Types/ranges of every YAML value are accepted by the nodes' declarations."""
    from rclpy.parameter import Parameter

    from free_bringup.graph.rig import module_graph, rig_graph
    from free_drivers.bno055.node import Bno055Node
    from free_drivers.module.node import ModuleNode
    from free_drivers.regulator.node import RegulatorNode
    c = cfg(config)
    specs = by_exe(rig_graph(c)) | by_exe(module_graph(c))
    for exe, cls in (('regulator_driver', RegulatorNode), ('bno055_imu', Bno055Node),
                     ('module_commander', ModuleNode)):
        params = dict(specs[exe].parameters)
        params['autostart'] = False if exe == 'regulator_driver' else params.get('autostart')
        params = {k: v for k, v in params.items() if v is not None}
        if exe == 'bno055_imu':
            params['port'] = '/nonexistent/tty'          # do not touch a real serial port
        node = cls(context=rclpy_context,
                   parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        try:
            for k, v in params.items():
                got = node.get_parameter(k).value
                assert (list(got) if isinstance(v, list) else got) == v, k
        finally:
            if hasattr(node, 'stop'):
                node.stop()
            node.destroy_node()


def test_default_rig_config_is_the_hardware_and_stand_ins_are_asked_for_by_name():
    """No --config: the rig/module graphs load the Bucknell hardware config, never stand-ins."""
    from free_bringup.graph.launcher import LaunchError, load_config, resolve_config
    for graph in ('rig', 'module'):
        c = load_config(None, graph)
        assert c['rig_run'] is True and c['regulator']['backend'] == 'nidaqmx'
        assert 'emulator' not in c['imu']
    # a launched sim graph runs (realtime) and records at once; lockstep is for experiments
    assert load_config(None, 'sim')['clock_mode'] == 'realtime' and not load_config(None, 'sim')['paused']
    for name in ('rig_simulated', 'rig_simulated.yaml'):
        c = load_config(name, 'rig')
        assert c['rig_run'] is False and c['regulator']['backend'] == 'simulated'
    assert resolve_config(str(CONFIG / 'rig_simulated.yaml'), 'rig') == str(CONFIG / 'rig_simulated.yaml')
    with pytest.raises(LaunchError, match='shipped: .*rig_simulated'):
        resolve_config('rig_simulatd', 'rig')


@pytest.mark.parametrize('imu,expected', [({'parameters': {'rate': 100.0}}, 0.5),
                                          ({'parameters': {'rate': 10.0}}, 2.5),
                                          ({'driver': 'vmu931', 'parameters': {'max_rate': 1000.0}}, 0.5),
                                          ({'parameters': {}, 'emulator': {'rate': 4.0}}, 6.25)])
def test_controller_sensor_timeout_is_derived_from_the_imu_rate(imu, expected):
    """0.1 s against a 100 Hz IMU tripped "IMU silent" on a loaded machine: 25 periods, >= 0.5 s."""
    from free_bringup.graph.rig import rig_graph
    ctl = [s for s in rig_graph({'imu': dict(imu, parameters=dict(imu['parameters'], port='/dev/x'))})
           if s.executable == 'controller'][0]
    assert ctl.parameters['sensor_timeout'] == pytest.approx(expected)
    given = rig_graph({'imu': {'parameters': {'port': '/dev/x'}}, 'controller': {'sensor_timeout': 0.7}})
    assert [s for s in given if s.executable == 'controller'][0].parameters['sensor_timeout'] == 0.7


@pytest.mark.parametrize('channel', [0, 2])
def test_the_regulator_follows_the_graphs_commander(channel):
    """command_source names the node of the same graph that commands pressure (its fully
    qualified name, as the graph starts it); a config can name another."""
    from free_bringup.graph.rig import module_graph, rig_graph
    c = cfg('rig_simulated.yaml')
    c['channel'] = channel
    s = by_exe(rig_graph(c))
    assert s['regulator_driver'].parameters['command_source'] == s['controller'].fq_name == \
        f'/free{channel}/controller'
    m = by_exe(module_graph(cfg('rig_bucknell.yaml')))
    assert m['regulator_driver'].parameters['command_source'] == m['module_commander'].fq_name
    c['regulator'] = dict(c.get('regulator') or {}, command_source='/lab/valve_master')
    assert by_exe(rig_graph(c))['regulator_driver'].parameters['command_source'] == '/lab/valve_master'
