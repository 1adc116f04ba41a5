"""Setuptools entry for the ament_python package hacoll_ros."""

from glob import glob
import importlib.util
import os

from setuptools import find_packages, setup

PACKAGE = 'hacoll_ros'
HERE = os.path.dirname(os.path.abspath(__file__))


def _node_table():
    """hacoll_ros/node_table.py, loaded by path (the package itself is not importable here)."""
    spec = importlib.util.spec_from_file_location(
        'hacoll_ros_node_table', os.path.join(HERE, PACKAGE, 'node_table.py'))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _tree(src: str, dest: str) -> list:
    """data_files entries installing every file below ``src`` to ``dest``."""
    out = []
    for root, _dirs, files in os.walk(src):
        if files:
            out.append((os.path.join(dest, os.path.relpath(root, src)).rstrip('/.'),
                        [os.path.join(root, f) for f in files]))
    return out


setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'benchmarks']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/launch', glob('launch/*.py')),
    ] + _tree('config', 'share/' + PACKAGE + '/config')
    + _tree('bags', 'share/' + PACKAGE + '/bags'),
    package_data={PACKAGE: ['py.typed']},
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='hacoll_ros developers',
    maintainer_email='hacoll@example.com',
    description='Human-behaviour-aware motion planning for Universal Robots arms.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        # every node, bringup and hacoll: hacoll_ros/node_table.py is the one list
        'console_scripts': _node_table().console_scripts(),
    },
)
