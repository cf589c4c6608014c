import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'free_sim'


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
    description=('Lumped dynamic model of a FREE (thesis ch. 2-3), the simulator node and the stand-ins '
                 'that need its physics: simulated camera, IMU emulator node, simulated DAQ backend.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'simulator = free_sim.simulator_node:main',
            'camera_sim = free_sim.camera_sim_node:main',
            'camera_sim_calibration = free_sim.camera_render:calibration_main',
            'imu_emulator = free_sim.imu_emulator_node:main',
        ],
        # stand-ins that plug into the rig drivers without those drivers importing the simulator
        'free_drivers.daq_backends': [
            'simulated = free_sim.daq_backend:SimulatedDaqBackend',
        ],
    },
)
