from setuptools import find_packages, setup

package_name = 'topology_manager'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={'topology_manager': ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='Consensus Framework Developers',
    maintainer_email='dev@example.com',
    description='Publishes the active (fixed or Markov-switching) communication graph.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'topology_manager = topology_manager.topology_node:main',
        ],
        # Found by consensus_agent.registry (consensus_agent never imports this package).
        'consensus_agent.nodes': [
            'topology_manager = topology_manager.topology_node:TopologyManagerNode',
        ],
    },
)
