"""GoalRun without ROS: what a goal needs before it is planned, and the waits for it."""

from __future__ import annotations

import threading
import time

import numpy as np

from hacoll_ros.core.execution.goal_manager import CANCELED, FAILED, GoalManager
from hacoll_ros.core.execution.goal_run import GoalRun, GoalRunPorts, PlanGoal, RunInputs

VALUES = {'joint_state_timeout': 0.2, 'joint_state_max_age': 1.0, 'mode': 'occ',
          'min_history': 1, 'execute': False, 'monitor': True}
TOPICS = {'robot_description_topic': '/robot_description', 'joint_states_topic': '/joint_states',
          'costmap_topic': '/human/costmap_grid'}


class Logger:
    """The node logger's interface, recorded."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def info(self, text: str, **_kw) -> None:
        self.lines.append(text)

    warning = error = debug = info


def _run(planner=None, robot=None, costmap=None, version=None, **values):
    """A GoalRun over a fake node: the inputs given, every output unused."""
    statuses = []
    goals = GoalManager(lambda goal, state, reason, **d: statuses.append((state, reason, d)))
    stats = {'costmaps': {'received': 0, 'rejected': 0, 'last_reason': ''}, 'monitor': {}}
    inputs = RunInputs(planner, robot, costmap, None, {**VALUES, **values}, version)

    def unused(*_args, **_kw):
        raise AssertionError('not reached before the plan')

    logger = Logger()
    ports = GoalRunPorts(
        now_ns=time.monotonic_ns, logger=logger, inputs=lambda: inputs, topic=TOPICS.__getitem__,
        feedback=unused, answer=unused, publish_trajectory=unused, publish_controller=unused,
        publish_path=unused, send=unused, event=unused, capsules=unused,
        tracking_unknown=lambda: None, live_version=lambda: (0, None), wait_prepared=unused,
        use_costmap=unused, human_distance=lambda: None, monitor_options=unused,
        ssm_options=unused, mark_dirty=lambda: None)
    run = GoalRun(goals, stats, threading.RLock(), ports)
    return run, goals.new_goal('goal_joints', goal_type=PlanGoal), statuses, logger


def test_without_a_robot_model_the_goal_fails_naming_the_description_topic():
    run, goal, statuses, _ = _run()
    run.run(goal)
    assert goal.state == FAILED and goal.failure == 'no_robot_model'
    assert '/robot_description' in goal.reason and len(statuses) == 1


def test_a_canceled_goal_ends_canceled_before_anything_else():
    run, goal, _, _ = _run()
    goal.request_cancel('canceled through ~/cancel')
    run.run(goal)
    assert goal.state == CANCELED and goal.reason == 'canceled through ~/cancel'


def test_without_a_joint_state_the_goal_waits_joint_state_timeout_then_fails():
    run, goal, _, _ = _run(planner=object(), robot=object())
    t0 = time.monotonic()
    run.run(goal)
    assert time.monotonic() - t0 >= 0.2
    assert goal.state == FAILED and goal.failure == 'no_joint_state'
    assert 'no joint state yet on /joint_states (waited joint_state_timeout 0.2 s)' == goal.reason


def test_a_joint_state_that_comes_during_the_wait_is_used():
    run, goal, _, logger = _run(planner=object(), robot=object(), joint_state_timeout=5.0)
    timer = threading.Timer(0.1, run.take_joint_state, (np.zeros(6), 0))
    timer.start()
    run.run(goal)
    timer.join()
    assert goal.failure == 'no_cost_map', goal.reason      # the next check: no map yet
    assert goal.reason.startswith('no cost map yet on /human/costmap_grid (costmap_publisher')
    assert any('waited' in line and 'for the first joint state' in line
               for line in logger.lines), logger.lines
    assert run.wake.is_set()


def test_a_map_without_history_is_not_planned_on():
    version = {'stamp': {'sec': 1, 'nanosec': 0}, 'layers': 'obstacles', 'history': 0}
    run, goal, _, _ = _run(planner=object(), robot=object(), costmap=object(), version=version)
    run.take_joint_state(np.zeros(6), 0)
    run.run(goal)
    assert goal.failure == 'no_history' and 'fewer than min_history 1' in goal.reason
    assert goal.map_version is version
    run.clear()
    assert run.joint_state is None and run.motion is None


def test_a_goal_waits_for_a_person_at_the_goal_or_in_the_way_of_every_path():
    """goal_wait: goal_in_live_body, or no_path while live bodies were the plan's constraint."""
    from types import SimpleNamespace

    from hacoll_ros.core.execution.goal_run import _person_blocks

    def result(failure, success=False):
        return SimpleNamespace(success=success, failure=failure)

    someone = SimpleNamespace(capsules=[object()])
    nobody = SimpleNamespace(capsules=[])
    assert _person_blocks(result('goal_in_live_body'), None)
    assert _person_blocks(result('no_path'), someone)
    assert not _person_blocks(result('no_path'), None)          # the map alone closes it
    assert not _person_blocks(result('no_path'), nobody)
    assert not _person_blocks(result('timeout'), someone)
    assert not _person_blocks(result(None, success=True), someone)


def test_a_plan_is_not_sent_before_a_controller_subscribes():
    """The controller topic is volatile: a message before the first subscription is lost."""
    import dataclasses

    run, goal, _, logger = _run()
    subscribers = {'n': 0}
    run._ports = dataclasses.replace(run._ports, controller_subscribers=lambda: subscribers['n'])
    t0 = time.monotonic()
    assert run._wait_for_controller(goal, 0.2) is None           # nobody: bounded, then no
    assert 0.2 <= time.monotonic() - t0 < 5.0
    threading.Timer(0.1, lambda: subscribers.update(n=1)).start()
    waited = run._wait_for_controller(goal, 5.0)
    assert waited is not None and 0.05 <= waited < 5.0
    assert any('waited' in line and 'controller' in line for line in logger.lines)
