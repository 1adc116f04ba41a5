"""The layer order of ARCHITECTURE.md, checked over the import graph of hacoll_ros.

Every ``import`` and ``from ... import`` in every module (also the ones inside functions) is
read with ``ast``; a module may import only the layers below its own, and the ROS-free layers
import no ROS client library or message package.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / 'hacoll_ros'

#: Layer -> the hacoll_ros layers its modules may import (core <- io <- ros <- nodes;
#: core/io <- sim <- evaluation <- commands; commands and the cli sit on top).
ALLOWED = {
    'core': {'core'},
    'io': {'core', 'io'},
    'sim': {'core', 'io', 'sim'},
    'evaluation': {'core', 'io', 'sim', 'evaluation'},
    'ros': {'core', 'io', 'ros'},
    'nodes': {'core', 'io', 'ros', 'nodes', 'node_table'},
    'commands': {'core', 'io', 'sim', 'evaluation', 'ros', 'nodes', 'commands', 'node_table'},
    'cli': {'core', 'commands'},
    'node_table': set(),            # the one list of node executables: standard library only
}
ROS_FREE = ('core', 'io', 'sim', 'evaluation')
ROS_PACKAGES = {'rclpy', 'rcl_interfaces', 'builtin_interfaces', 'rosidl_runtime_py', 'launch',
                'launch_ros', 'rosgraph_msgs', 'diagnostic_msgs'}


def _is_ros(top: str) -> bool:
    return top in ROS_PACKAGES or top.endswith('_msgs') or top.endswith('_srvs')


def _layer(path: Path) -> str:
    parts = path.relative_to(PACKAGE).parts
    return parts[0] if len(parts) > 1 else Path(parts[0]).stem


def _imports(path: Path):
    """Yield ``(line, module)`` for every absolute import in ``path``."""
    for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.lineno, node.module
            if node.module == 'hacoll_ros':         # from hacoll_ros import core
                for alias in node.names:
                    yield node.lineno, f'hacoll_ros.{alias.name}'


def _modules():
    return sorted(p for p in PACKAGE.rglob('*.py') if _layer(p) != '__init__')


def violations(paths) -> list[str]:
    """Return one line per import that breaks the layer order."""
    out = []
    for path in paths:
        layer = _layer(path)
        allowed = ALLOWED.get(layer)
        assert allowed is not None, f'{path}: layer {layer!r} is not in ARCHITECTURE.md'
        for line, module in _imports(path):
            parts = module.split('.')
            where = f'{path.relative_to(PACKAGE.parent)}:{line}'
            if parts[0] == 'hacoll_ros' and len(parts) > 1 and parts[1] not in allowed:
                out.append(f'{where}: {layer} imports {module}')
            elif layer in ROS_FREE and _is_ros(parts[0]):
                out.append(f'{where}: {layer} must not import ROS ({module})')
    return out


def test_every_import_follows_the_layer_order():
    modules = _modules()
    assert len(modules) > 40        # the walk found the package
    assert violations(modules) == []


@pytest.mark.parametrize('layer, source, broken', [
    ('evaluation', 'from hacoll_ros.commands.build_map import accumulate\n', 'commands'),
    ('core', 'def f():\n    import rclpy\n', 'ROS'),
    ('io', 'from sensor_msgs.msg import PointCloud2\n', 'ROS'),
    ('ros', 'from hacoll_ros import nodes\n', 'nodes'),
])
def test_the_check_catches_a_wrong_import(tmp_path, monkeypatch, layer, source, broken):
    fake = tmp_path / 'hacoll_ros'
    (fake / layer).mkdir(parents=True)
    path = fake / layer / 'bad.py'
    path.write_text(source)
    monkeypatch.setattr(__import__(__name__), 'PACKAGE', fake)
    found = violations([path])
    assert len(found) == 1 and broken in found[0], found
