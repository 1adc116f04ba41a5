"""Start real node executables as processes and wait on real DDS traffic."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import yaml

REPO = Path(__file__).resolve().parents[2]


def write_params(tmp_path: Path, node_name: str, params: dict) -> Path:
    """Write a ``node_name: ros__parameters:`` YAML file and return its path."""
    path = tmp_path / f'{node_name}.yaml'
    path.write_text(yaml.safe_dump({node_name: {'ros__parameters': params}}))
    return path


def start_node(module: str, *ros_args: str, params_file: Path | None = None,
               extra_args: tuple[str, ...] = (), log_path: Path | None = None
               ) -> subprocess.Popen:
    """Start ``python -m hacoll_ros.nodes.<module>`` with the test's ROS environment."""
    cmd = [sys.executable, '-m', f'hacoll_ros.nodes.{module}', *extra_args]
    if params_file or ros_args:
        cmd += ['--ros-args']
        if params_file:
            cmd += ['--params-file', str(params_file)]
        cmd += list(ros_args)
    out = open(log_path, 'wb') if log_path else subprocess.DEVNULL
    return subprocess.Popen(cmd, cwd=REPO, env=node_env(), stdout=out,
                            stderr=subprocess.STDOUT, start_new_session=True)


def node_env() -> dict:
    """
    The test's environment for a node process, its log written as it happens.

    Python and rcutils write a log file line by line (block buffered, a node still running when
    a test gives up on it had written nothing), and a fatal signal prints every thread's
    Python stack (:func:`dump_stacks`).
    """
    env = dict(os.environ)
    env.setdefault('PYTHONUNBUFFERED', '1')
    env.setdefault('RCUTILS_LOGGING_BUFFERED_STREAM', '0')
    env.setdefault('PYTHONFAULTHANDLER', '1')
    return env


def dump_stacks(proc: subprocess.Popen, timeout: float = 5.0) -> None:
    """
    End a node process that hangs with SIGABRT: its threads' Python stacks go to its log.

    (``PYTHONFAULTHANDLER`` from :func:`node_env`.) Waits up to ``timeout`` s, then kills.
    """
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGABRT)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)


def stop_process(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
    """Send ``sig`` and wait; kill after ``timeout`` s. Returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.returncode


def destroy_when_idle(node, *subscriptions, settle: float = 0.5) -> None:
    """
    Destroy ``subscriptions`` of ``node`` after spinning it ``settle`` s with the traffic over.

    rclpy's executor keeps the entities of a partly consumed batch of ready callbacks "in
    use" between two ``spin_once`` calls, and ``destroy_subscription`` then waits in C, for
    ever, for them to be released (out of reach of pytest's timeout): after a burst, spin
    until every pending callback ran before destroying.
    """
    import rclpy
    deadline = time.monotonic() + settle
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    for sub in subscriptions:
        node.destroy_subscription(sub)


def spin_until(node, predicate: Callable[[], bool], timeout: float = 20.0) -> bool:
    """Spin ``node`` until ``predicate()`` is true or ``timeout`` seconds pass."""
    import rclpy
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
        if predicate():
            return True
    return predicate()


#: The final states of a stomp_planner goal on its ``~/status``.
FINAL_GOAL_STATES = ('succeeded', 'failed', 'canceled')


def new_goal_id(node, statuses: list, before: int, timeout: float = 30.0) -> int:
    """
    Spin ``node`` until ``statuses`` holds a goal id above ``before``; return the lowest.

    ``statuses``: the planner's ``~/status`` messages received so far, as dicts (a list the
    caller's subscription appends to).
    """
    assert spin_until(node, lambda: any(s['goal_id'] > before for s in statuses), timeout), \
        f'no status for a goal after {before}: {statuses[-5:]}'
    return min(s['goal_id'] for s in statuses if s['goal_id'] > before)


def send_joint_goal(node, publisher, joint_names, statuses: list, q,
                    timeout: float = 30.0) -> int:
    """Publish the joint goal ``q`` (rad) on ``publisher``; return its id from ``statuses``."""
    from sensor_msgs.msg import JointState
    before = max((s['goal_id'] for s in statuses), default=0)
    publisher.publish(JointState(name=list(joint_names), position=[float(v) for v in q]))
    return new_goal_id(node, statuses, before, timeout)


def final_goal_status(node, statuses: list, goal_id: int, timeout: float = 30.0) -> dict:
    """Spin ``node`` until goal ``goal_id`` has its final status; assert it has one; return it."""
    def finals():
        return [s for s in statuses
                if s['goal_id'] == goal_id and s['state'] in FINAL_GOAL_STATES]
    assert spin_until(node, lambda: bool(finals()), timeout), \
        f'goal {goal_id} did not finish: {statuses[-5:]}'
    assert len(finals()) == 1, finals()
    return finals()[0]


def ros_node_fixture(node_name: str, scope: str = 'module', fixture_name: str = 'ros_node'):
    """Return a pytest fixture that yields an rclpy node named ``node_name`` + ``_<pid>``.

    The fixture initialises rclpy, creates the node, and on teardown destroys it and calls
    ``rclpy.try_shutdown()``. Assign it in a test module: ``ros_node = ros_node_fixture(...)``.
    The pid suffix keeps the name unique across concurrent pytest processes (xdist workers,
    two runs on one machine); ``node.get_name()`` is the name.
    """
    import pytest

    @pytest.fixture(scope=scope, name=fixture_name)
    def _ros_node():
        import rclpy
        rclpy.init()
        node = rclpy.create_node(f'{node_name}_{os.getpid()}')
        yield node
        node.destroy_node()
        rclpy.try_shutdown()

    return _ros_node


def call_service(node, srv_type, name: str, request, timeout: float = 10.0,
                 wait_timeout: float | None = None, resend_period: float | None = None):
    """Call service ``name`` from ``node`` and return the response.

    Asserts that the service appears within ``wait_timeout`` s (default: ``timeout``) and that
    the response arrives within ``timeout`` s of spinning ``node``. The client is destroyed.

    ``resend_period`` (s), for idempotent requests only: send the request again when no answer
    came within that time. DDS may report a service available once the request writer matched
    but before the server's response writer matched the client's reader; the answer to a
    request sent in that window is lost (seen on a loaded 2-core CI run).
    """
    import time
    import rclpy
    cli = node.create_client(srv_type, name)
    try:
        assert cli.wait_for_service(timeout_sec=timeout if wait_timeout is None
                                    else wait_timeout), f'{name} not available'
        deadline = time.monotonic() + timeout
        futures = []
        while True:
            futures.append(cli.call_async(request))
            left = deadline - time.monotonic()
            step = left if resend_period is None else min(left, resend_period)
            rclpy.spin_until_future_complete(node, futures[-1], timeout_sec=max(step, 0.0))
            done = [f for f in futures if f.done()]
            if done:
                return done[0].result()
            if time.monotonic() >= deadline:
                break
        raise AssertionError(f'{name} did not answer ({len(futures)} request(s) in {timeout} s)')
    finally:
        node.destroy_client(cli)


def set_parameters(node, target: str, values: dict, timeout: float = 10.0,
                   wait_timeout: float | None = None) -> list:
    """Set ``values`` (name -> value) on node ``target`` in one SetParameters call.

    Returns the list of ``SetParametersResult`` (one per value, in order). Timeouts as in
    :func:`call_service`.
    """
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                            for k, v in values.items()])
    return call_service(node, SetParameters, f'/{target}/set_parameters', req, timeout,
                        wait_timeout, resend_period=2.0).results


def get_parameter(node, target: str, name: str, timeout: float = 10.0,
                  wait_timeout: float | None = None):
    """Return the Python value of parameter ``name`` of node ``target`` (GetParameters)."""
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python
    res = call_service(node, GetParameters, f'/{target}/get_parameters',
                       GetParameters.Request(names=[name]), timeout, wait_timeout,
                       resend_period=2.0)
    return parameter_value_to_python(res.values[0])
