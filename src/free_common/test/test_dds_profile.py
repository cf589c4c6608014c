"""The bench's Fast DDS profile: shipped, well-formed, applied unless the user set one, and
loaded by Fast DDS without a parser error in a real rclpy process."""
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

from free_common import dds

NS = '{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}'


def _ns_to_s(elem) -> float:
    return float(elem.findtext(f'{NS}sec') or 0) + float(elem.findtext(f'{NS}nanosec') or 0) * 1e-9


def test_profile_is_installed_and_sets_the_two_periods():
    assert dds.PROFILE.is_file(), f'{dds.PROFILE} missing: package_data of free_common'
    root = ET.parse(dds.PROFILE).getroot()
    hb = root.find(f'{NS}data_writer/{NS}times/{NS}heartbeatPeriod')
    lease = root.find(f'{NS}participant/{NS}rtps/{NS}builtin/{NS}discovery_config/{NS}leaseAnnouncement')
    assert hb is not None and _ns_to_s(hb) == 0.1
    assert lease is not None and _ns_to_s(lease) == 0.5
    for tag in ('data_writer', 'participant'):
        assert root.find(f'{NS}{tag}').get('is_default_profile') == 'true'


def test_apply_sets_both_variables_and_respects_a_users_profile():
    env = dds.apply({})
    assert all(env[v] == str(dds.PROFILE) for v in dds.ENV_VARS)
    for v in dds.ENV_VARS:   # either variable set by the user: neither is touched
        mine = {v: '/home/me/my_profile.xml'}
        assert dds.apply(dict(mine)) == mine


def test_fast_dds_loads_it_without_complaint():
    """A real participant with the profile: Fast DDS prints XMLPARSER errors for a bad file."""
    env = dds.apply({k: v for k, v in os.environ.items() if k not in dds.ENV_VARS})
    env['ROS_DOMAIN_ID'] = '0'
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'OFF'
    code = ('import rclpy; rclpy.init(); n = rclpy.create_node("dds_profile_probe"); '
            'p = n.create_publisher(__import__("std_msgs.msg").msg.Float64, "x", 1); '
            'n.destroy_node(); rclpy.shutdown(); print("ok")')
    r = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == 'ok', r.stdout + r.stderr
    assert 'XMLPARSER' not in r.stderr and 'Error' not in r.stderr, r.stderr
