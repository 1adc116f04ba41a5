"""hacoll_ros/node_table.py is the one list of nodes: setup.py, bringup, launch and demo agree.

The launch file cannot run here (no ``launch`` package in a wheel-only install): it is parsed,
and its ``generate_launch_description`` is run against small recording stand-ins for the launch
classes it uses, so what it would start (executables, names, parameter files, which nodes are
lifecycle nodes and how they are driven) is checked against the table.
"""

import ast
import importlib
import runpy
import subprocess
import sys
import types

from lifecycle_msgs.msg import Transition
import pytest
import yaml

from hacoll_ros.node_table import console_scripts, MANAGED, MOCK_CONTROLLER, node, NODE_NAMES, \
    NODES, PIPELINE
from hacoll_ros.ros.lifecycle import ManagedNode
from support.ros import REPO


def _strings(path):
    tree = ast.parse(path.read_text(encoding='utf-8'))
    return {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
            and isinstance(n.value, str)}


def test_table_lists_exactly_the_node_modules_each_with_main_and_config():
    modules = sorted(p.stem for p in (REPO / 'hacoll_ros' / 'nodes').glob('*.py')
                     if p.stem not in ('__init__', 'bringup'))
    assert sorted(NODE_NAMES) == modules
    assert len(set(NODE_NAMES)) == len(NODES)
    for entry in NODES:
        mod = importlib.import_module(entry.module)
        assert callable(mod.main), entry
        assert mod.NODE_NAME == entry.name            # executable = module = node name
        config = REPO / 'config' / entry.config
        assert config.is_file(), config
        # keyed /**/<node>: (any namespace, hacoll_ros.ros.names); a plain key would not apply
        assert f'/**/{entry.name}' in yaml.safe_load(config.read_text()), config
    assert set(PIPELINE) < set(NODE_NAMES)
    with pytest.raises(KeyError, match='known'):
        node('no_such_node')


def test_setup_py_takes_its_entry_points_from_the_table(tmp_path):
    setup_py = REPO / 'setup.py'
    assert not _strings(setup_py) & set(NODE_NAMES), 'setup.py names nodes of its own'
    assert 'node_table.py' in _strings(setup_py)
    # what setuptools makes of setup.py: the console scripts of the table, nothing else
    proc = subprocess.run([sys.executable, str(setup_py), '-q', 'egg_info', '-e',
                           str(tmp_path)], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    entry_points = next(tmp_path.glob('*.egg-info')) / 'entry_points.txt'
    lines = [line.strip() for line in entry_points.read_text().splitlines()]
    scripts = sorted(line for line in lines if line and not line.startswith('['))
    assert scripts == sorted(console_scripts())
    names = {s.split(' = ')[0] for s in scripts}
    assert names == set(NODE_NAMES) | {'bringup', 'hacoll'}


def test_bringup_knows_the_table_and_starts_the_pipeline_by_default():
    from hacoll_ros.nodes import bringup
    assert bringup.KNOWN_NODES == NODE_NAMES
    cfg = yaml.safe_load((REPO / 'config' / 'bringup.yaml').read_text())
    assert tuple(cfg['nodes']) == PIPELINE
    config = bringup.BringupConfig.load(None)
    assert config.nodes == PIPELINE
    for name in NODE_NAMES:
        cmd = bringup.node_command(name, config)
        assert cmd[1:3] == ['-m', node(name).module]
        assert cmd[cmd.index('--params-file') + 1].endswith(f'config/{name}.yaml')
    with pytest.raises(Exception, match='unknown nodes'):
        bringup.BringupConfig(nodes=('skeleton_ingest', 'no_such_node'))


def test_demo_starts_the_pipeline_and_the_recorder():
    from hacoll_ros.commands import demo
    assert demo.PIPELINE == PIPELINE + ('session_recorder',)
    assert set(demo.PIPELINE) <= set(NODE_NAMES)


class _Recorded:
    """Stand-in for a launch class: keeps its constructor arguments."""

    made = []

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs
        _Recorded.made.append(self)


def test_launch_file_starts_the_pipeline_of_the_table(monkeypatch):
    path = REPO / 'launch' / 'hacoll.launch.py'
    tree = ast.parse(path.read_text(encoding='utf-8'))
    imports = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert 'hacoll_ros.node_table' in imports
    assert not _strings(path) & set(NODE_NAMES), 'the launch file names nodes of its own'

    class Node(_Recorded):
        pass

    class LifecycleNode(Node):
        pass

    class EmitEvent(_Recorded):
        pass

    class RegisterEventHandler(_Recorded):
        pass

    class OnStateTransition(_Recorded):
        pass

    class ChangeState(_Recorded):
        pass

    def matches_action(action):
        return ('matches', action)

    fake = {'launch': types.ModuleType('launch'),
            'launch.actions': types.ModuleType('launch.actions'),
            'launch.conditions': types.ModuleType('launch.conditions'),
            'launch.events': types.ModuleType('launch.events'),
            'launch.substitutions': types.ModuleType('launch.substitutions'),
            'launch_ros': types.ModuleType('launch_ros'),
            'launch_ros.actions': types.ModuleType('launch_ros.actions'),
            'launch_ros.event_handlers': types.ModuleType('launch_ros.event_handlers'),
            'launch_ros.events': types.ModuleType('launch_ros.events'),
            'launch_ros.events.lifecycle': types.ModuleType('launch_ros.events.lifecycle')}
    fake['launch'].LaunchDescription = type('LaunchDescription', (_Recorded,), {})
    fake['launch.actions'].DeclareLaunchArgument = type('DeclareLaunchArgument',
                                                        (_Recorded,), {})
    fake['launch.actions'].EmitEvent = EmitEvent
    fake['launch.actions'].LogInfo = type('LogInfo', (_Recorded,), {})
    fake['launch.actions'].RegisterEventHandler = RegisterEventHandler
    fake['launch.events'].matches_action = matches_action
    fake['launch.conditions'].IfCondition = type('IfCondition', (_Recorded,), {})
    fake['launch.substitutions'].LaunchConfiguration = type('LaunchConfiguration',
                                                            (_Recorded,), {})
    fake['launch_ros.actions'].Node = Node
    fake['launch_ros.actions'].LifecycleNode = LifecycleNode
    fake['launch_ros.event_handlers'].OnStateTransition = OnStateTransition
    fake['launch_ros.events.lifecycle'].ChangeState = ChangeState
    for name, module in fake.items():
        monkeypatch.setitem(sys.modules, name, module)
    import ament_index_python.packages as index
    monkeypatch.setattr(index, 'get_package_share_directory', lambda package: str(REPO))
    _Recorded.made.clear()
    description = runpy.run_path(str(path))['generate_launch_description']()
    nodes = [m for m in _Recorded.made if isinstance(m, Node)]
    optional = [n for n in nodes if 'condition' in n.kwargs]
    nodes = [n for n in nodes if 'condition' not in n.kwargs]
    assert [n.kwargs['executable'] for n in nodes] == list(PIPELINE)
    # the mock controller only with the launch argument mock_controller (default false)
    assert [n.kwargs['executable'] for n in optional] == [MOCK_CONTROLLER]
    assert optional[0].kwargs['condition'].args[0].args == ('mock_controller',)
    declared = {a.args[0]: a.kwargs for a in _Recorded.made
                if type(a).__name__ == 'DeclareLaunchArgument'}
    assert declared['mock_controller']['default_value'] == 'false'
    for n in nodes:
        assert n.kwargs['package'] == 'hacoll_ros' and n.kwargs['name'] == n.kwargs['executable']
        params_file = n.kwargs['parameters'][0]
        assert params_file == str(REPO / 'config' / f'{n.kwargs["executable"]}.yaml')
        assert (REPO / 'config' / f'{n.kwargs["executable"]}.yaml').is_file()
    assert all(n in description.args[0] for n in nodes)
    # the lifecycle nodes of the table (and only they) are LifecycleNode actions started with
    # autostart false, configured at start and activated on reaching inactive
    managed = [n for n in nodes if isinstance(n, LifecycleNode)]
    assert [n.kwargs['executable'] for n in managed] == [p for p in PIPELINE if p in MANAGED]
    assert managed, 'no lifecycle node in the pipeline'
    for n in managed:
        assert {'autostart': False} in n.kwargs['parameters']
        changes = [c.kwargs['transition_id'] for c in _Recorded.made
                   if isinstance(c, ChangeState)
                   and c.kwargs['lifecycle_node_matcher'] == ('matches', n)]
        assert sorted(changes) == sorted([Transition.TRANSITION_CONFIGURE,
                                          Transition.TRANSITION_ACTIVATE]), changes
        handlers = [h for h in _Recorded.made if isinstance(h, OnStateTransition)
                    and h.kwargs['target_lifecycle_node'] is n]
        assert {(h.kwargs['start_state'], h.kwargs['goal_state']) for h in handlers} == {
            ('configuring', 'inactive'), ('configuring', 'unconfigured')}
    for n in nodes:
        if not isinstance(n, LifecycleNode):
            assert not any('autostart' in p for p in n.kwargs['parameters']
                           if isinstance(p, dict))


def test_bringup_drives_the_lifecycle_nodes_of_the_table():
    from hacoll_ros.nodes import bringup
    assert bringup.MANAGED_NODES == MANAGED
    assert set(MANAGED) <= set(NODE_NAMES)
    config = bringup.BringupConfig.load(None)
    for name in NODE_NAMES:
        cmd = bringup.node_command(name, config)
        assert ('autostart:=false' in cmd) == (name in MANAGED), (name, cmd)
        mod = importlib.import_module(node(name).module)
        node_class = next(v for v in vars(mod).values() if isinstance(v, type)
                          and v.__module__ == mod.__name__ and hasattr(v, 'get_name'))
        assert issubclass(node_class, ManagedNode) == (name in MANAGED), name
