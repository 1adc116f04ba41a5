"""hacoll_ros.ros.names and the recorder's pattern expansion: relative names, deprecated params."""

import pytest
import rclpy
from rclpy.node import Node

from hacoll_ros.nodes.session_recorder import expand_pattern
from hacoll_ros.ros import names


class _Logger:
    def __init__(self):
        self.warnings = []

    def warning(self, text):
        self.warnings.append(text)


class _Node:
    """Only the logger of a node (the function uses nothing else)."""

    def __init__(self):
        self.logger = _Logger()

    def get_logger(self):
        return self.logger


@pytest.mark.parametrize('value, used, warned', [
    ('', 'human/skeleton', None),
    ('human/skeleton', 'human/skeleton', None),
    ('/burst/skeleton', '/burst/skeleton', '-r human/skeleton:=/burst/skeleton'),
    ('other', 'other', '-r human/skeleton:=other'),
    ('/human/skeleton', '/human/skeleton', 'old absolute default; delete the parameter'),
])
def test_deprecated_topic_parameter(value, used, warned):
    node = _Node()
    assert names.deprecated_topic_parameter(node, {'output_topic': value}, 'output_topic',
                                            names.SKELETON) == used
    if warned is None:
        assert node.logger.warnings == []
    else:
        (text,) = node.logger.warnings
        assert 'parameter output_topic is deprecated' in text and warned in text, text


def test_pipeline_names_are_relative():
    for name in (names.SKELETON, names.OCCUPANCY, names.COSTMAP, names.COSTMAP_CLOUD,
                 names.COSTMAP_GRID,
                 names.JOINT_STATES, names.ROBOT_DESCRIPTION, names.UR_CONTROLLER,
                 names.BODY_TRACKING):
        assert not name.startswith(('/', '~'))


@pytest.mark.parametrize('pattern, namespace, expected', [
    ('human/*', '/', '/human/*'),
    ('human/*', '/cell_a', '/cell_a/human/*'),
    ('/rosout', '/cell_a', '/rosout'),
    ('~/*', '/', '/session_recorder/*'),
    ('~/*', '/cell_a', '/cell_a/session_recorder/*'),
    (' joint_states ', '/a/b', '/a/b/joint_states'),
])
def test_recorder_patterns_expand_like_topic_names(pattern, namespace, expected):
    assert expand_pattern(pattern, namespace, 'session_recorder') == expected


def test_expansion_agrees_with_rclpy():
    rclpy.init(args=['--ros-args', '-r', '__ns:=/cell_a'])
    try:
        node = Node('session_recorder')
        for pattern in ('human/skeleton', '~/status', '/rosout'):
            assert expand_pattern(pattern, node.get_namespace(), node.get_name()) == \
                node.resolve_topic_name(pattern)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
