import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'free_control'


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
    description=('PID and cubic-trajectory control of FREE rotation, '
                 'controller node and tuning tools.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'controller = free_control.controller_node:main',
            'pressure_schedule = free_control.pressure_schedule_node:main',
        ],
    },
)
