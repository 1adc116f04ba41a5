"""ParameterTable (hacoll_ros.ros.params): declaration with descriptions, validation on set.

Runs a real rclpy node in the test process and changes its parameters both directly and via
its ``~/set_parameters`` service from a second node, as ``ros2 param set`` would.
"""

import itertools
import os

import pytest
import rclpy
from rcl_interfaces.srv import DescribeParameters, SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.ros.params import (finite_vector, in_range, non_empty, one_of, ParameterTable,
                                   ParamSpec, positive)

_names = (f'params_test_{os.getpid()}_{i}' for i in itertools.count())


@pytest.fixture(scope='module', autouse=True)
def ros():
    rclpy.init()
    yield
    rclpy.try_shutdown()


def _specs():
    return (
        ParamSpec('mode', 'a', 'the mode', check=one_of('a', 'b')),
        ParamSpec('rate', 2.0, 'rate, Hz', check=positive, constraints='> 0'),
        ParamSpec('lo', 0.1, 'lower bound, m', check=in_range(0.0, 10.0)),
        ParamSpec('hi', 1.0, 'upper bound, m', check=in_range(0.0, 10.0)),
        ParamSpec('xyz', [0.0, 0.0, 0.0], 'offset, m', check=finite_vector(3)),
        ParamSpec('quat', [], 'quaternion or empty', check=finite_vector(0, 4),
                  array_type='double_array'),
        ParamSpec('topic', 'in', 'input topic', check=non_empty, read_only=True),
    )


def _cross(values):
    return None if values['lo'] < values['hi'] else 'lo must be < hi'


def _make(overrides=(), on_change=None):
    node = rclpy.create_node(next(_names), parameter_overrides=list(overrides))
    table = ParameterTable(node, _specs(), cross_check=_cross, on_change=on_change)
    return node, table


def test_declares_defaults_and_descriptions():
    node, table = _make()
    try:
        assert table.values == {'mode': 'a', 'rate': 2.0, 'lo': 0.1, 'hi': 1.0,
                                'xyz': [0.0, 0.0, 0.0], 'quat': [], 'topic': 'in'}
        desc = node.describe_parameter('rate')
        assert desc.description == 'rate, Hz'
        assert desc.additional_constraints == '> 0'
        assert node.describe_parameter('topic').read_only
    finally:
        node.destroy_node()


def test_valid_change_applied_and_reported():
    seen = []
    node, table = _make(on_change=seen.append)
    try:
        results = node.set_parameters([Parameter('mode', value='b'),
                                       Parameter('quat', value=[0.0, 0.0, 0.0, 1.0])])
        assert all(r.successful for r in results)
        assert table['mode'] == 'b'
        assert table['quat'] == [0.0, 0.0, 0.0, 1.0]
        assert seen == [{'mode'}, {'quat'}]
    finally:
        node.destroy_node()


@pytest.mark.parametrize('name, value, words', [
    ('mode', 'c', 'one of a, b'),
    ('rate', -1.0, '> 0'),
    ('rate', float('nan'), '> 0'),
    ('xyz', [1.0, 2.0], '3 finite'),
    ('xyz', [1.0, float('inf'), 0.0], '3 finite'),
    ('hi', 0.05, 'lo must be < hi'),
    ('topic', 'other', 'read-only'),
])
def test_bad_value_refused_with_reason(name, value, words):
    seen = []
    node, table = _make(on_change=seen.append)
    try:
        before = table.values
        result = node.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful
        assert words in result.reason
        assert table.values == before
        assert node.get_parameter(name).value == before[name]
        assert seen == []
    finally:
        node.destroy_node()


def test_wrong_type_refused():
    node, table = _make()
    try:
        result = node.set_parameters([Parameter('rate', value='fast')])[0]
        assert not result.successful and 'type' in result.reason.lower()
        assert table['rate'] == 2.0
    finally:
        node.destroy_node()


def test_bad_initial_value_fails_at_declaration():
    with pytest.raises(ConfigError, match='mode'):
        _make([Parameter('mode', value='zzz')])
    with pytest.raises(ConfigError, match='lo must be < hi'):
        _make([Parameter('lo', value=5.0)])
    node, table = _make([Parameter('quat', value=[0.0, 0.0, 1.0, 0.0]),
                         Parameter('topic', value='elsewhere')])
    try:
        assert table['quat'] == [0.0, 0.0, 1.0, 0.0]
        assert table['topic'] == 'elsewhere'
    finally:
        node.destroy_node()


def test_integers_accepted_for_floats_at_start():
    node, table = _make([Parameter('rate', value=3), Parameter('xyz', value=[1, 2, 3]),
                         Parameter('quat', value=[0, 0, 0, 1])])
    try:
        assert table['rate'] == 3.0 and isinstance(table['rate'], float)
        assert table['xyz'] == [1.0, 2.0, 3.0]
        assert table['quat'] == [0.0, 0.0, 0.0, 1.0]
        assert node.get_parameter('rate').type_ == Parameter.Type.DOUBLE
    finally:
        node.destroy_node()
    with pytest.raises(ConfigError, match='rate'):
        _make([Parameter('rate', value=-3)])  # converted, then still checked


def test_empty_default_needs_array_type():
    with pytest.raises(ConfigError):
        ParamSpec('x', [], 'an empty list')


def test_set_parameters_service_refuses_with_reason():
    """The ~/set_parameters service (what ``ros2 param set`` calls) gives the same reasons."""
    node, table = _make()
    client_node = rclpy.create_node(next(_names))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    executor.add_node(client_node)
    try:
        cli = client_node.create_client(SetParameters, f'/{node.get_name()}/set_parameters')
        assert cli.wait_for_service(timeout_sec=10.0)
        req = SetParameters.Request(parameters=[
            Parameter('rate', value=0.0).to_parameter_msg(),
            Parameter('mode', value='b').to_parameter_msg()])
        future = cli.call_async(req)
        executor.spin_until_future_complete(future, timeout_sec=10.0)
        bad, good = future.result().results
        assert not bad.successful and 'rate=0.0 refused' in bad.reason
        assert good.successful
        assert table['rate'] == 2.0 and table['mode'] == 'b'
        desc = client_node.create_client(DescribeParameters,
                                         f'/{node.get_name()}/describe_parameters')
        assert desc.wait_for_service(timeout_sec=10.0)
        future = desc.call_async(DescribeParameters.Request(names=['lo']))
        executor.spin_until_future_complete(future, timeout_sec=10.0)
        assert future.result().descriptors[0].description == 'lower bound, m'
    finally:
        executor.shutdown()
        client_node.destroy_node()
        node.destroy_node()
