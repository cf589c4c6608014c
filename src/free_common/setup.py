from setuptools import find_packages, setup

package_name = 'free_common'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['fastdds_profile.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='FREE bench developers',
    maintainer_email='bench@free-bench.invalid',
    description=('FREE bench shared core: topic contract, QoS, units, '
                 'raw CDR, hot loop, parameters, run_node.'),
    license='Apache-2.0',
    entry_points={'console_scripts': []},
)
