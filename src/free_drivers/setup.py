import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'free_drivers'


def _data(folder, pattern):
    files = sorted(glob(os.path.join(folder, pattern)))
    return [(os.path.join('share', package_name, folder), files)] if files else []


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        *_data('config', '*.yaml'),
        *_data('launch', '*.launch.py'),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='FREE bench developers',
    maintainer_email='bench@free-bench.invalid',
    description=('Rig drivers, per device a protocol (no rclpy) and its node: TR regulators via NI USB-6001 '
                 'DAQ, serial IMUs, four-FREE module commander; byte-exact pty emulators.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'regulator_driver = free_drivers.regulator.node:main',
            'razor_imu = free_drivers.razor.node:main',
            'bno055_imu = free_drivers.bno055.node:main',
            'vmu931_imu = free_drivers.vmu931.node:main',
            'arduino_bridge = free_drivers.arduino.node:main',
            'module_commander = free_drivers.module.node:main',
            'device_emulator = free_drivers.emulators.cli:main',
        ],
    },
)
