"""ament_python package espo_ros (the library, the nodes and the ``espo`` CLI)."""
import xml.etree.ElementTree as ET
from glob import glob

from setuptools import find_packages, setup

package_name = 'espo_ros'
# package.xml is the one place the version is written (ROS tools read it there).
version = ET.parse('package.xml').getroot().findtext('version')

setup(
    name=package_name,
    version=version,
    packages=find_packages(
        include=['espo_ros', 'espo_ros.*', 'sim_node', 'sim_node.*',
                 'learner_node', 'learner_node.*', 'recorder_node', 'recorder_node.*',
                 'policy_node', 'policy_node.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', sorted(glob('launch/*.py'))),
        ('share/' + package_name + '/config', sorted(glob('config/*.yaml'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='espo_ros maintainers',
    maintainer_email='espo@example.com',
    description='ROS 2 node-based safe reinforcement learning stack (ESPO)',
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': [
            'espo = espo_ros.executable:main',
            'sim_node = sim_node.executable:main',
            'learner_node = learner_node.executable:main',
            'recorder_node = recorder_node.executable:main',
            'policy_node = policy_node.executable:main',
        ],
    },
)
