from setuptools import find_packages, setup

package_name = 'free_vision'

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
    description=('Camera measurement of the end cap: camera driver, tracker, calibration, '
                 'IMU/camera rotation fusion and the image compressor.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'camera = free_vision.camera_node:main',
            'camera_tracker = free_vision.camera_tracker_node:main',
            'rotation_fusion = free_vision.rotation_fusion_node:main',
            'camera_calibrate = free_vision.calibrate_cli:main',
            'image_compressor = free_vision.image_compressor_node:main',
        ],
    },
)
