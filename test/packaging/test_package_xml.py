"""package.xml declares exactly what the code imports, with rosdep keys that exist.

The imports of ``hacoll_ros/`` and ``launch/`` are read with ``ast`` (also those inside
functions); each third-party top-level module must be in :data:`ROSDEP_KEYS` (its rosdep key)
or :data:`PIP_ONLY` (no rosdep key: installed with pip from requirements.txt and named in a
package.xml comment, never under an invented key).

Where the keys were checked (ros/rosdistro): ``rosdep/python.yaml`` has python3-numpy,
python3-scipy, python3-yaml, python3-matplotlib, python3-tqdm and python3-pytest, and no key
for mcap, mcap-ros2-support, rosbags, edt, lz4, zstandard or toppra (neither plain nor
``-pip``; toppra as reported by the change that added it);
``jazzy/distribution.yaml`` releases pinocchio, ompl, ament_index_python (ament_index) and the
diagnostics stack, and no example-robot-data. The ROS message and client packages are the core
packages of Jazzy (rclpy, rcl_interfaces, lifecycle_msgs, common_interfaces, launch,
launch_ros).
"""

import ast
import sys
import xml.etree.ElementTree as ET

from support.ros import REPO

#: Top-level module -> the rosdep key that provides it.
ROSDEP_KEYS = {
    'rclpy': 'rclpy',
    'rcl_interfaces': 'rcl_interfaces',
    'builtin_interfaces': 'builtin_interfaces',
    'ament_index_python': 'ament_index_python',
    'std_msgs': 'std_msgs',
    'std_srvs': 'std_srvs',
    'geometry_msgs': 'geometry_msgs',
    'sensor_msgs': 'sensor_msgs',
    'nav_msgs': 'nav_msgs',
    'trajectory_msgs': 'trajectory_msgs',
    'visualization_msgs': 'visualization_msgs',
    'diagnostic_msgs': 'diagnostic_msgs',
    'lifecycle_msgs': 'lifecycle_msgs',
    'launch': 'launch',
    'launch_ros': 'launch_ros',
    'numpy': 'python3-numpy',
    'scipy': 'python3-scipy',
    'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib',
    'tqdm': 'python3-tqdm',
    'pinocchio': 'pinocchio',
    'ompl': 'ompl',
}

#: Top-level module -> PyPI distribution, for modules without a rosdep key.
PIP_ONLY = {
    'mcap': 'mcap',
    'rosbags': 'rosbags',
    'edt': 'edt',
    'lz4': 'lz4',
    'zstandard': 'zstandard',
    'toppra': 'toppra',
    'threadpoolctl': 'threadpoolctl',
}

#: Runtime dependencies that are not imported (data read from their install prefix).
PIP_ONLY_DATA = ('example-robot-data',)

#: Keys an earlier package.xml used that rosdep does not have.
NOT_ROSDEP_KEYS = ('python3-edt-pip', 'python3-mcap-ros2-support-pip', 'python3-rosbags-pip',
                   'python3-mcap-pip', 'example-robot-data')


def _imported_modules():
    found = {}
    files = sorted((REPO / 'hacoll_ros').rglob('*.py')) + sorted((REPO / 'launch').glob('*.py'))
    for path in files:
        tree = ast.parse(path.read_text(encoding='utf-8'), str(path))
        for n in ast.walk(tree):
            if isinstance(n, ast.Import):
                names = [a.name for a in n.names]
            elif isinstance(n, ast.ImportFrom) and n.level == 0 and n.module:
                names = [n.module]
            else:
                continue
            for name in names:
                top = name.split('.')[0]
                if top not in sys.stdlib_module_names and top != 'hacoll_ros':
                    found.setdefault(top, set()).add(str(path.relative_to(REPO)))
    return found


def _package_xml():
    root = ET.parse(REPO / 'package.xml').getroot()
    deps = {}
    for tag in ('depend', 'exec_depend', 'build_depend', 'test_depend'):
        deps[tag] = [e.text.strip() for e in root.iter(tag)]
    return deps, (REPO / 'package.xml').read_text(encoding='utf-8')


def test_every_imported_module_has_a_documented_dependency():
    modules = _imported_modules()
    unknown = {m: sorted(files) for m, files in modules.items()
               if m not in ROSDEP_KEYS and m not in PIP_ONLY}
    assert not unknown, f'add these to ROSDEP_KEYS or PIP_ONLY (and package.xml): {unknown}'
    assert not set(ROSDEP_KEYS) & set(PIP_ONLY)


def test_package_xml_declares_exactly_the_imported_modules_keys():
    modules = _imported_modules()
    deps, _ = _package_xml()
    declared = deps['exec_depend'] + deps['depend']
    assert len(declared) == len(set(declared)), declared
    wanted = {ROSDEP_KEYS[m] for m in modules if m in ROSDEP_KEYS}
    assert set(declared) == wanted, (f'missing: {sorted(wanted - set(declared))}, not imported: '
                                     f'{sorted(set(declared) - wanted)}')


def test_no_invented_keys_and_pip_only_dependencies_are_named():
    deps, text = _package_xml()
    every = [k for keys in deps.values() for k in keys]
    assert not set(every) & set(NOT_ROSDEP_KEYS), sorted(set(every) & set(NOT_ROSDEP_KEYS))
    assert not [k for k in every if k.endswith('-pip')], 'a -pip key: check it exists in rosdep'
    requirements = (REPO / 'requirements.txt').read_text(encoding='utf-8').lower()
    readme = (REPO / 'README.md').read_text(encoding='utf-8')
    comment = text[text.index('<!-- pip only'):]
    comment = comment[:comment.index('-->')]
    for dist in list(PIP_ONLY.values()) + list(PIP_ONLY_DATA):
        assert dist in comment, f'{dist}: say in package.xml that it is pip-only'
        assert f'\n{dist}>=' in '\n' + requirements, f'{dist} not in requirements.txt'
        assert f'`{dist}`' in readme, f'{dist}: the README dependency list does not name it'
