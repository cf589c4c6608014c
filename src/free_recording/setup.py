from setuptools import find_packages, setup

package_name = 'free_recording'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='FREE bench developers',
    maintainer_email='bench@free-bench.invalid',
    description=("The bench's recorder (every run to an MCAP bag, crash-safe) "
                 "and player (a bag back into a live graph)."),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'recorder = free_recording.recorder:main',
            'player = free_recording.player_node:main',
        ],
    },
)
