"""The layer order of ARCHITECTURE.md, checked over the import graph of hacoll_ros.

Every ``import`` and ``from ... import`` in every module (also the ones inside functions) is
read with ``ast``; a module may import only the layers below its own, and the ROS-free layers
import no ROS client library or message package. Inside ``core`` the subpackages follow the
data (``human`` -> ``maps`` -> ``robot`` -> ``planning`` -> ``execution``, over the foundation
modules directly in ``core/``), and no module of the package is part of an import circle.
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
#: The core subpackages in the order data flows: each may import the core foundation (the
#: modules directly in ``core/``) and the subpackages before it, never one after it.
CORE_ORDER = ('human', 'maps', 'robot', 'planning', 'execution')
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


def _core_rank(parts) -> int:
    """Rank of a module path (``('core', 'maps', ...)``) in CORE_ORDER; -1 = the foundation."""
    if len(parts) >= 2 and parts[1] in CORE_ORDER:
        return CORE_ORDER.index(parts[1])
    return -1


def core_violations(paths) -> list[str]:
    """Return one line per import inside ``core`` against the subpackage order."""
    out = []
    for path in paths:
        parts = path.relative_to(PACKAGE).parts
        if parts[0] != 'core' or len(parts) < 2:
            continue
        if len(parts) == 2 and parts[1] != '__init__.py':
            rank = -1                               # a foundation module: itself only
        elif len(parts) == 2:
            continue                                # core/__init__.py: documentation only
        else:
            rank = CORE_ORDER.index(parts[1]) if parts[1] in CORE_ORDER else None
            assert rank is not None, f'{path}: core/{parts[1]} is not in CORE_ORDER'
        for line, module in _imports(path):
            target = module.split('.')
            if target[:2] != ['hacoll_ros', 'core'] or len(target) < 3:
                continue
            other = _core_rank(target[1:])
            if other > rank or (rank == -1 and target[2] in CORE_ORDER):
                where = f'{path.relative_to(PACKAGE.parent)}:{line}'
                out.append(f'{where}: core/{"/".join(parts[1:-1]) or "."} imports {module}')
    return out


def _module_name(path: Path) -> str:
    parts = ('hacoll_ros',) + path.relative_to(PACKAGE).with_suffix('').parts
    return '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)


def import_cycles(paths) -> list[list[str]]:
    """Return the import circles (strongly connected modules) among ``paths``, sorted."""
    names = {_module_name(p): p for p in paths}

    def resolve(module: str) -> str | None:
        while module and module not in names:
            module = module.rpartition('.')[0]
        return module or None

    graph = {}
    for name, path in names.items():
        targets = set()
        for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'), str(path))):
            if isinstance(node, ast.Import):
                targets.update(resolve(a.name) for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                for alias in node.names:       # from pkg import submodule, or a name of pkg
                    targets.add(resolve(f'{node.module}.{alias.name}'))
        graph[name] = sorted(t for t in targets if t is not None and t != name)
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(v: str) -> None:                 # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(cycles)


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


def test_the_core_subpackages_import_in_the_order_data_flows():
    modules = [p for p in _modules() if p.relative_to(PACKAGE).parts[0] == 'core']
    found = {p.relative_to(PACKAGE).parts[1] for p in modules}
    assert set(CORE_ORDER) <= found, found     # the walk found every subpackage
    assert core_violations(modules) == []


def test_no_module_is_part_of_an_import_circle():
    assert import_cycles(_modules() + sorted(PACKAGE.rglob('__init__.py'))) == []


@pytest.mark.parametrize('where, source', [
    ('human', 'from hacoll_ros.core.maps.scene import Scene\n'),
    ('robot', 'def f():\n    from hacoll_ros.core.planning import timing\n'),
    ('.', 'from hacoll_ros.core.human.skeleton import LINK_ENDS\n'),
])
def test_the_core_order_check_catches_an_upward_import(tmp_path, monkeypatch, where, source):
    fake = tmp_path / 'hacoll_ros'
    folder = fake / 'core' / where
    folder.mkdir(parents=True)
    path = folder / 'bad.py'
    path.write_text(source)
    monkeypatch.setattr(__import__(__name__), 'PACKAGE', fake)
    found = core_violations([path])
    assert len(found) == 1 and 'imports hacoll_ros.core.' in found[0], found


def test_the_circle_check_finds_a_circle(tmp_path, monkeypatch):
    fake = tmp_path / 'hacoll_ros'
    (fake / 'evaluation').mkdir(parents=True)
    (fake / 'evaluation' / 'a.py').write_text('from hacoll_ros.evaluation import b\n')
    (fake / 'evaluation' / 'b.py').write_text('def f():\n    import hacoll_ros.evaluation.a\n')
    (fake / 'evaluation' / 'c.py').write_text('from hacoll_ros.evaluation.a import x\n')
    monkeypatch.setattr(__import__(__name__), 'PACKAGE', fake)
    paths = sorted((fake / 'evaluation').glob('*.py'))
    assert import_cycles(paths) == [['hacoll_ros.evaluation.a', 'hacoll_ros.evaluation.b']]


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
