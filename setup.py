from glob import glob
import os

from setuptools import find_packages
from setuptools import setup

package_name = 'ofc'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={'ofc_nodes': ['fastdds_profile.xml', 'fastdds_profile_network.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages',
            ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'config'),
            sorted(glob('config/*.yaml') + glob('config/*.xml'))),
        (os.path.join('share', package_name, 'config', 'studies'),
            sorted(glob('config/studies/*.yaml'))),
        (os.path.join('share', package_name, 'launch'), sorted(glob('launch/*.launch.xml'))),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='ofc maintainers',
    maintainer_email='ofc@example.com',
    description='Output-feedback controller of Do, Jiang and Pan (2004) for a '
                'differential-drive robot.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'ofc-sim = ofc_robot.cli:main',
            'ofc-check = ofc_robot.check_cli:main',
            'ofc-study = ofc_robot.study_cli:main',
            'ofc-identify = ofc_robot.identify_cli:main',
            'ofc-loop = ofc_nodes.tools.loop:main',
            'ofc-compose = ofc_nodes.tools.compose:main',
            'ofc-robot = ofc_nodes.robot:main',
            'fault_injector = ofc_nodes.tools.fault_injector:main',
            'plant_simulator = ofc_nodes.plant_simulator:main',
            'observer = ofc_nodes.observer:main',
            'controller = ofc_nodes.controller:main',
            'reference = ofc_nodes.reference:main',
        ],
    },
)
