"""ExecutionSupervisor (the node's monitoring decision flow) on its own: outcomes and counters."""

import numpy as np

from hacoll_ros.core.execution_supervisor import ExecutionSupervisor, FAILED, SUCCEEDED
from hacoll_ros.core.layers.live_human import LiveHumans
from hacoll_ros.core.monitor import MonitorOptions
from hacoll_ros.core.robot_model import RobotModel
from hacoll_ros.core.scene import Scene
from hacoll_ros.core.timing import time_parameterize

START = np.array([-1.4, -1.2, 1.5, -1.87, -1.5708, 0.0])
GOAL = np.array([1.0, -1.2, 1.5, -1.87, -1.5708, 0.0])


def _supervisor(clock, sent):
    robot = RobotModel.from_scene(Scene.load(None))
    traj = time_parameterize(np.linspace(START, GOAL, 20), None, robot.joint_names)
    n = robot.dof
    limits = (np.full(n, 3.0), np.full(n, 5.0), robot.limits.lower, robot.limits.upper)
    humans = LiveHumans()

    def send(t, stamp):
        sent.append((t, stamp))
        return []

    def plan(*args):
        raise AssertionError('no plan without a body')

    sup = ExecutionSupervisor(traj, GOAL, robot, limits, MonitorOptions(), 2.0,
                              clock=lambda: clock[0], stamp_ns=lambda: int(clock[0] * 1e9),
                              plan=plan, send=send, capsules=humans.capsules,
                              trajectory_valid=lambda t: True)
    return sup, traj


def test_following_the_trajectory_succeeds_at_its_end_without_any_check_failing():
    clock, sent = [0.0], []
    sup, traj = _supervisor(clock, sent)
    out = None
    for t in np.arange(0.0, traj.duration + 0.1, 0.008):
        clock[0] = t
        out = sup.step(traj.sample(np.array([min(t, traj.duration)]))[0][0], t, version=0)
        if out is not None:
            break
    assert out is not None and out.state == SUCCEEDED
    assert sup.counts['reached'] == 1 and sup.counts['executions'] == 1
    assert sup.counts.get('checks', 0) == 1      # one version of the (empty) live layer
    assert not sent and sup.execution['min_separation'] is None


def test_an_arm_that_does_not_follow_and_one_that_never_arrives_fail():
    clock, sent = [0.0], []
    sup, traj = _supervisor(clock, sent)
    clock[0] = 0.6
    out = sup.step(START + 0.5, 0.6)
    assert out.state == FAILED and out.failure == 'not_followed'
    sup, traj = _supervisor(clock := [0.0], [])
    clock[0] = traj.duration + 2.5
    out = sup.step(START, clock[0])
    assert out.state == FAILED and out.failure == 'execution_timeout'
    assert sup.counts['execution_timeouts'] == 1
