"""
Topic names: every node uses relative names and the old ``*_topic`` parameters are deprecated.

All topics and services of the suite are relative names (``human/skeleton``, ``joint_states``,
``~/plan``), so ``--ros-args -r __ns:=/cell_a`` moves a whole pipeline into a namespace and
``-r human/skeleton:=/other/skel`` remaps one topic, as with any ROS 2 node. The only absolute
name is ``/diagnostics`` (by ROS convention one aggregated topic per system).

The ``*_topic`` parameters that only renamed a topic duplicate what remapping does. They stay
declared (read-only, default ``''``) so old parameter files keep working: a non-empty value is
still honoured, with a warning naming the remap rule to use instead
(:func:`deprecated_topic_parameter`). Parameters that do more than rename (``marker_topic: ''``
switches an input off, ``pose_topic`` names an optional input that has no fixed name) are kept.
"""

from __future__ import annotations

from typing import Any, Mapping

from rclpy.node import Node

# The fixed relative names of the pipeline's topics (resolved in the node's namespace).
SKELETON = 'human/skeleton'
OCCUPANCY = 'human/occupancy'
COSTMAP = 'human/costmap'
COSTMAP_CLOUD = 'human/costmap_cloud'
#: The compact planner-facing cost map (issue 9 section 2).
COSTMAP_GRID = 'human/costmap_grid'
JOINT_STATES = 'joint_states'
ROBOT_DESCRIPTION = 'robot_description'
UR_CONTROLLER = 'scaled_joint_trajectory_controller/joint_trajectory'
BODY_TRACKING = 'body_tracking_data'


def deprecated_topic_description(name: str) -> str:
    """Return the parameter description of a deprecated ``*_topic`` parameter for ``name``."""
    return (f"deprecated, remap instead (--ros-args -r {name}:=<topic>); '' = the relative "
            f'name {name}; a non-empty value is still honoured, with a warning')


def deprecated_topic_parameter(node: Node, params: Mapping[str, Any], parameter: str,
                               name: str) -> str:
    """
    Return the topic name a node uses for ``name``, honouring a deprecated ``*_topic`` value.

    Parameters
    ----------
    node
        The node (for its logger).
    params
        The node's parameter values.
    parameter
        The deprecated parameter (``output_topic``, ...), default ``''``.
    name
        The relative topic name used when the parameter is empty.

    Returns
    -------
    str
        ``name``, or the parameter's value when it is set (after a warning that names the
        remap rule doing the same).

    """
    value = str(params[parameter] or '')
    if not value or value == name:
        return name
    if value == '/' + name:
        node.get_logger().warning(
            f'parameter {parameter} is deprecated (it duplicates remapping): {value!r} is the '
            f'old absolute default; delete the parameter to use the relative name {name} '
            f'(the same topic in the root namespace); honouring {value!r} for now')
    else:
        node.get_logger().warning(
            f'parameter {parameter} is deprecated (it duplicates remapping): use '
            f'--ros-args -r {name}:={value} instead; honouring {parameter}={value!r} for now')
    return value
