from setuptools import find_packages, setup

package_name = 'free_continuum'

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
    description=('Continuum model of a FREE (thick-walled incompressible Ogden / neo-Hookean tube '
                 'with one helical fibre family): statics from geometry and material, predicted '
                 'lumped parameters, design studies; plain Python, no rclpy.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [],
    },
)
