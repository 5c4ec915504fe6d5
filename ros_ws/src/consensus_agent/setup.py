from setuptools import find_packages, setup

package_name = 'consensus_agent'

setup(
    name=package_name,
    version='0.1.0',
    # Installs BOTH python packages of this ROS package: consensus_core (ROS-free design
    # library) and consensus_agent (rclpy nodes).
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={
        'consensus_core': ['py.typed'],
        'consensus_agent': ['py.typed'],
    },
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='Consensus Framework Developers',
    maintainer_email='dev@example.com',
    description='Agent and recorder nodes for distributed output consensus, '
                'and the ROS-free design library consensus_core.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'agent_node = consensus_agent.agent_node:main',
            'agent_host = consensus_agent.agent_host:main',
            'recorder_node = consensus_agent.recorder_node:main',
        ],
        # Node classes by kind (consensus_agent.registry): the in-process runner finds every node here,
        # including those of packages that depend on this one (topology_manager registers its own).
        'consensus_agent.nodes': [
            'agent = consensus_agent.agent_node:AgentNode',
            'recorder = consensus_agent.recorder_node:RecorderNode',
        ],
    },
)
