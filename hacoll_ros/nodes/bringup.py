"""
Start the hacoll_ros node suite from one config file and shut it down cleanly.

There is no ``ros2 launch`` in a wheel-only ROS install, so ``bringup`` is a small process
supervisor: it starts each configured node as its own process (``python -m
hacoll_ros.nodes.<name> --ros-args --params-file ...``), forwards SIGINT/SIGTERM to all of them,
waits for them to exit (killing stragglers after a grace period) and returns non-zero when a node
failed. On a full ROS install, ``launch/hacoll.launch.py`` does the same through ``ros2 launch``.

With ``respawn: true`` a node that exits with an error is restarted after a delay that grows
exponentially (``respawn_delay`` * ``respawn_factor`` ** k, capped at ``respawn_max_delay``,
k = restarts within the last ``respawn_window`` s). A node that has been restarted
``max_restarts`` times within ``respawn_window`` s and fails again is reported (log error, state
``given_up`` in the status) and left down; the other nodes keep running, and ``bringup`` exits 1
when it stops. The state of every node (``running``, ``waiting`` for a restart, ``given_up``,
``exited``, ``configure_failed``, ``activate_failed``; pid, starts, restart delays, last exit
code, lifecycle state) is logged on every change and, with ``status_file`` /
``--status-file``, written there as JSON. A node killed by a signal leaves its Fast DDS
shared-memory files behind, and a port file left half made can keep any new participant from
starting: when one is, the Fast DDS files that no live process maps or locks
(:mod:`hacoll_ros.ros.shm_leftovers`) are removed before its restart (those of earlier kills
whose peers have gone; the killed node's own stay while the other nodes still map them).
A started process must come up: within ``ready_timeout`` s its node appears in the ROS graph
(a ``/rosout`` writer of its name that was not there before it started, so a killed
predecessor still in the graph does not count; status ``ready``, ``up_after_s``). One that does
not, or a managed one that never answers ``get_state``, is taken for hung while it starts (a
participant stuck in its shared-memory transport never gets there), killed (``hung`` counts
it) and restarted like a node that died (not checked with ``--disable-rosout-logs``).

Managed nodes (:data:`MANAGED_NODES`: ``costmap_publisher``, ``stomp_planner``,
``session_recorder``, rclpy lifecycle nodes) are started with ``autostart:=false`` and driven
through their ``<node>/get_state`` and ``<node>/change_state`` services (``lifecycle_msgs``), as
nav2's lifecycle manager does: configure, then activate, one node after the other in the
configured order at start. Each process is driven by a :class:`LifecycleDriver` advanced from
the supervisor's loop (nothing waits there): it asks the process its state with clients made
for that process, sends a request again after ``lifecycle_retry`` s without an answer, and
gives up after ``lifecycle_timeout`` s per transition. A node that fails to configure (or to
activate) is reported (log error with the node's own reason, read
from ``/rosout``; state ``configure_failed`` / ``activate_failed`` and ``reason`` in the
status, its name in ``configure_failed``), stopped and left down; the other nodes keep
running, and ``bringup`` exits 1 when it stops. On shutdown the active managed nodes are
deactivated first (in reverse order: the planner cancels its running goal with a final
status, the recorder finalizes its bag), then every node is signalled. A respawned managed node
is driven back to ``active`` (the others stay watched meanwhile: a second node that dies is
restarted too); the status file's ``lifecycle`` / ``lifecycle_at`` are the state the running
process itself last answered and when (``null`` until it answered). ``manage_lifecycle: false``
lets the managed nodes configure and activate themselves (their ``autostart``) instead.

Usage::

    bringup [--config config/bringup.yaml] [--nodes a,b] [--params-file extra.yaml]
            [--scene-file scene.yaml] [--status-file status.json] [--mock-controller]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rcl_interfaces.msg import Log
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
import yaml

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.maps.scene import default_config_dir
from hacoll_ros.node_table import MANAGED, MOCK_CONTROLLER as MOCK_CONTROLLER_NODE, node, \
    NODE_NAMES
from hacoll_ros.ros.shm_leftovers import remove_leftovers

LOG = logging.getLogger('bringup')
#: s between two looks at the ROS graph for nodes that have not come up yet.
READY_CHECK_PERIOD = 0.5

#: Every node executable of the package (from :mod:`hacoll_ros.node_table`).
KNOWN_NODES = NODE_NAMES
#: The lifecycle nodes, configured and activated by bringup through ~/change_state (from
#: :mod:`hacoll_ros.node_table`).
MANAGED_NODES = MANAGED
#: The node ``mock_controller: true`` adds: the UR mock hardware with the scaled JTC.
MOCK_CONTROLLER = MOCK_CONTROLLER_NODE
#: The state a successful transition ends in.
_GOAL_STATES = {Transition.TRANSITION_CONFIGURE: 'inactive',
                Transition.TRANSITION_ACTIVATE: 'active',
                Transition.TRANSITION_DEACTIVATE: 'inactive'}


@dataclass(frozen=True)
class BringupConfig:
    """
    What to start: node names, extra parameter files, the scene file, respawn policy.

    Parameters
    ----------
    nodes
        Node executables to start (of :data:`KNOWN_NODES`).
    params_files
        Extra ROS parameter files for every node, in order.
    scene_file
        Scene YAML for every node ('' = each node's default).
    respawn
        Restart a node that exits with an error.
    grace_s
        Seconds the nodes get to exit after SIGINT/SIGTERM before they are killed.
    respawn_delay
        Delay before the first restart, s (> 0).
    respawn_factor
        Growth of the delay per restart within ``respawn_window`` (>= 1).
    respawn_max_delay
        Cap of the delay, s (>= ``respawn_delay``).
    max_restarts
        Restarts allowed within ``respawn_window``; one more failure leaves the node down.
    respawn_window
        Sliding window, s, over which restarts are counted (> 0).
    status_file
        JSON file rewritten with the state of every node on every change ('' = none).
    manage_lifecycle
        Drive the managed nodes' transitions (configure, activate; deactivate at stop);
        False: they configure and activate themselves (``autostart``).
    lifecycle_timeout
        Seconds a managed process gets to answer its first ``get_state`` and to finish each
        transition (> 0).
    lifecycle_retry
        Seconds after which an unanswered ``get_state`` / ``change_state`` request is sent
        again (> 0, <= ``lifecycle_timeout``): a killed node stays in the ROS graph for a
        while, and a request that went to it is answered by nobody.
    mock_controller
        Also start :data:`MOCK_CONTROLLER` (``mock_ur_controller``, first), the UR cell
        without a robot: it executes the planner's trajectories and publishes
        ``joint_states``. Off by default: on a real cell ``ur_robot_driver`` owns those topics.
    ready_timeout
        Seconds a started node gets to appear in the ROS graph (its node name in bringup's
        namespace); one that does not is taken for hung while it starts (a process stuck in
        its DDS transport never gets there) and killed, then restarted as a node that died
        (with ``respawn``). 0: no check (>= 0).

    """

    nodes: tuple[str, ...]
    params_files: tuple[str, ...] = ()
    scene_file: str = ''
    respawn: bool = False
    grace_s: float = 10.0
    respawn_delay: float = 1.0
    respawn_factor: float = 2.0
    respawn_max_delay: float = 30.0
    max_restarts: int = 5
    respawn_window: float = 300.0
    status_file: str = ''
    manage_lifecycle: bool = True
    lifecycle_timeout: float = 60.0
    lifecycle_retry: float = 1.0
    mock_controller: bool = False
    ready_timeout: float = 60.0

    def __post_init__(self) -> None:
        if self.mock_controller and MOCK_CONTROLLER not in self.nodes:
            object.__setattr__(self, 'nodes', (MOCK_CONTROLLER,) + tuple(self.nodes))
        unknown = [n for n in self.nodes if n not in KNOWN_NODES]
        if unknown:
            raise ConfigError(f'unknown nodes {unknown}; known: {list(KNOWN_NODES)}')
        if not self.nodes:
            raise ConfigError('bringup needs at least one node')
        if len(set(self.nodes)) != len(self.nodes):
            raise ConfigError(f'a node is listed twice: {list(self.nodes)}')
        for path in self.params_files:
            if not Path(path).is_file():
                raise ConfigError(f'params file {path} does not exist')
        if self.grace_s <= 0:
            raise ConfigError('grace_s must be > 0')
        if not self.respawn_delay > 0:
            raise ConfigError(f'respawn_delay must be > 0 s, got {self.respawn_delay}')
        if not self.respawn_factor >= 1:
            raise ConfigError(f'respawn_factor must be >= 1, got {self.respawn_factor}')
        if not self.respawn_max_delay >= self.respawn_delay:
            raise ConfigError(f'respawn_max_delay ({self.respawn_max_delay} s) must be >= '
                              f'respawn_delay ({self.respawn_delay} s)')
        if isinstance(self.max_restarts, bool) or not isinstance(self.max_restarts, int) \
                or self.max_restarts < 0:
            raise ConfigError(f'max_restarts must be an integer >= 0, got {self.max_restarts!r}')
        if not self.respawn_window > 0:
            raise ConfigError(f'respawn_window must be > 0 s, got {self.respawn_window}')
        if not self.lifecycle_timeout > 0:
            raise ConfigError(f'lifecycle_timeout must be > 0 s, got {self.lifecycle_timeout}')
        if not 0 < self.lifecycle_retry <= self.lifecycle_timeout:
            raise ConfigError(f'lifecycle_retry must be > 0 s and <= lifecycle_timeout '
                              f'({self.lifecycle_timeout} s), got {self.lifecycle_retry}')
        if not self.ready_timeout >= 0:
            raise ConfigError(f'ready_timeout must be >= 0 s (0: no check), got '
                              f'{self.ready_timeout}')

    def managed(self, name: str) -> bool:
        """Tell whether bringup drives the lifecycle transitions of node ``name``."""
        return self.manage_lifecycle and name in MANAGED_NODES

    def restart_delay(self, recent_restarts: int) -> float:
        """Delay, s, before the next restart when ``recent_restarts`` happened in the window."""
        return min(self.respawn_max_delay,
                   self.respawn_delay * self.respawn_factor ** max(0, int(recent_restarts)))

    @classmethod
    def load(cls, path: str | Path | None) -> 'BringupConfig':
        """Read a bringup YAML (``None`` = the bundled config/bringup.yaml)."""
        path = Path(path) if path else default_config_dir() / 'bringup.yaml'
        try:
            cfg = yaml.safe_load(path.read_text(encoding='utf-8')) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise ConfigError(f'cannot read bringup config {path}: {exc}') from None
        if not isinstance(cfg, dict):
            raise ConfigError(f'bringup config {path} is not a mapping')
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(cfg) - known)
        if unknown:
            raise ConfigError(f'bringup config {path}: unknown keys {unknown}; known: '
                              f'{sorted(known)}')
        base = path.parent
        files = tuple(str((base / p) if not Path(p).is_absolute() else p)
                      for p in cfg.get('params_files') or ())
        kwargs = {k: v for k, v in cfg.items() if k not in ('nodes', 'params_files')}
        try:
            for key in ('grace_s', 'respawn_delay', 'respawn_factor', 'respawn_max_delay',
                        'respawn_window', 'lifecycle_timeout', 'lifecycle_retry',
                        'ready_timeout'):
                if key in kwargs:
                    kwargs[key] = float(kwargs[key])
        except (TypeError, ValueError):
            raise ConfigError(f'bringup config {path}: {key} must be a number, got '
                              f'{kwargs[key]!r}') from None
        for key in ('respawn', 'manage_lifecycle', 'mock_controller'):
            if key in kwargs:
                kwargs[key] = bool(kwargs[key])
        for key in ('scene_file', 'status_file'):
            if key in kwargs:
                kwargs[key] = str(kwargs[key] or '')
        return cls(nodes=tuple(cfg.get('nodes') or ()), params_files=files, **kwargs)


def node_command(name: str, config: BringupConfig,
                 extra_ros_args: Sequence[str] = ()) -> list[str]:
    """Command line that starts node ``name`` with its parameters."""
    entry = node(name)
    cmd = [sys.executable, '-m', entry.module, '--ros-args']
    own = default_config_dir() / entry.config
    if own.is_file():
        cmd += ['--params-file', str(own)]
    for path in config.params_files:
        cmd += ['--params-file', path]
    if config.scene_file:
        cmd += ['-p', f'scene_file:={config.scene_file}']
    if config.managed(name):
        cmd += ['-p', 'autostart:=false']
    cmd += list(extra_ros_args)
    return cmd


@dataclass
class NodeState:
    """What the supervisor knows about one node."""

    state: str = 'waiting'  # running | waiting | given_up | exited | configure/activate_failed
    lifecycle: str | None = None        # managed: the state this process last answered
    lifecycle_at: float | None = None   # when it answered it (time.time(), s)
    reason: str = ''                    # why a managed node failed to configure or activate
    pid: int | None = None
    starts: int = 0
    last_exit_code: int | None = None
    restart_times: list[float] = dataclasses.field(default_factory=list)  # monotonic
    delays: list[float] = dataclasses.field(default_factory=list)         # scheduled, s
    next_start: float = 0.0             # monotonic time of the next start while waiting
    ready_at: float | None = None       # when this process was seen in the ROS graph (time.time())
    up_after: float | None = None       # s from its start to then
    hung: int = 0                       # processes killed for not coming up (ready_timeout)

    def report(self, now: float) -> dict:
        """JSON-ready view (``next_start_in`` in s while waiting)."""
        return {'state': self.state, 'pid': self.pid, 'starts': self.starts,
                'restarts': max(0, self.starts - 1), 'last_exit_code': self.last_exit_code,
                'delays': [round(d, 3) for d in self.delays],
                'next_start_in': round(max(0.0, self.next_start - now), 3)
                if self.state == 'waiting' else None,
                'lifecycle': self.lifecycle,
                'lifecycle_at': round(self.lifecycle_at, 3) if self.lifecycle_at else None,
                'ready': self.ready_at is not None,
                'up_after_s': None if self.up_after is None else round(self.up_after, 3),
                'hung': self.hung, 'reason': self.reason}


class LifecycleClient:
    """
    The rclpy node of bringup's own context that talks to the managed nodes.

    The context is private (the process may use the default one, as ``hacoll demo`` does) and
    installs no signal handlers (bringup has its own). The last ERROR each node logged on
    ``/rosout`` is kept, to give the reason of a failed transition. Nothing here blocks: the
    supervisor's loop spins it (:meth:`spin`) and advances one :class:`LifecycleDriver` per
    managed process.
    """

    def __init__(self, env: dict, namespace: str = '') -> None:
        self.namespace = namespace.rstrip('/')
        self.context = Context()
        domain = env.get('ROS_DOMAIN_ID', '')
        kwargs = {'domain_id': int(domain)} if domain.strip().isdigit() else {}
        rclpy.init(args=[], context=self.context,
                   signal_handler_options=SignalHandlerOptions.NO, **kwargs)
        self.node = rclpy.create_node(f'bringup_lifecycle_{os.getpid()}',
                                      context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.errors: dict[str, str] = {}
        self.node.create_subscription(Log, '/rosout', self._on_log, QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL))

    def _on_log(self, msg: Log) -> None:
        if msg.level >= Log.ERROR:
            self.errors[msg.name.rsplit('.', 1)[-1]] = msg.msg

    def spin(self, seconds: float) -> None:
        """Process callbacks (answers, the /rosout subscription) for ``seconds``."""
        deadline = time.monotonic() + seconds
        while True:
            left = deadline - time.monotonic()
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, left)))
            if left <= 0:
                return

    def close(self) -> None:
        """Destroy the node and shut the private context down."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


class LifecycleDriver:
    """
    Drives one process incarnation of a managed node to ``target``, one step per :meth:`step`.

    A state machine advanced from the supervisor's loop, never waiting itself: it asks the node
    its state (``get_state``, safe to repeat) with a fresh client per process, so that a
    client matched to a killed process (which stays in the ROS graph for a while and answers
    nothing) is never used again; a request not answered within ``retry`` s is given up and
    sent again. From the state the node answered it triggers the next transition (configure,
    activate or deactivate) once; while that transition is not answered it asks the state
    again every ``retry`` s (an answer lost on a response path not yet matched, or a request
    that went to nobody, shows there) and sends the transition again when the node is still
    in the state before it. ``timeout`` s bound the wait for the first answer and for each
    transition. :attr:`state` / :attr:`answered_at` are the last state the node itself
    answered and when (``time.time()``).
    """

    #: transition to take from a stable state towards 'active' / 'inactive'.
    _NEXT = {('unconfigured', 'active'): Transition.TRANSITION_CONFIGURE,
             ('inactive', 'active'): Transition.TRANSITION_ACTIVATE,
             ('unconfigured', 'inactive'): Transition.TRANSITION_CONFIGURE,
             ('active', 'inactive'): Transition.TRANSITION_DEACTIVATE}
    _NAMES = {Transition.TRANSITION_CONFIGURE: 'configure',
              Transition.TRANSITION_ACTIVATE: 'activate',
              Transition.TRANSITION_DEACTIVATE: 'deactivate'}

    def __init__(self, client: LifecycleClient, name: str, target: str, timeout: float,
                 retry: float) -> None:
        self.client, self.name, self.target = client, name, target
        self.timeout, self.retry = timeout, retry
        base = f'{client.namespace}/{name}'
        self._get = client.node.create_client(GetState, f'{base}/get_state')
        self._change = client.node.create_client(ChangeState, f'{base}/change_state')
        self.state: str | None = None       # last state the node answered
        self.answered_at: float | None = None
        self.done = False
        self.error = ''                     # why the target was not reached ('' = not failed)
        self.failed_transition = ''         # 'configure' | 'activate' | 'deactivate'
        self.tries = 0                      # requests sent (get_state and change_state)
        self._get_future = None
        self._get_sent = 0.0
        self._transition: int | None = None     # the transition asked for, not answered yet
        self._from: str | None = None           # the state it was asked from
        self._change_future = None
        self._change_sent = 0.0
        self._since = time.monotonic()          # start of the current wait (bounded)
        self.started = self._since
        self._refused_at: float | None = None   # change_state said no: why (/rosout)?
        self._answered_mono = 0.0

    @property
    def finished(self) -> bool:
        """Tell whether the target was reached or the driver gave up."""
        return self.done or bool(self.error)

    def close(self) -> None:
        """Destroy this incarnation's clients."""
        for cli, future in ((self._get, self._get_future), (self._change, self._change_future)):
            if future is not None and not future.done():
                cli.remove_pending_request(future)
            self.client.node.destroy_client(cli)
        self._get_future = self._change_future = None

    def step(self, now: float | None = None) -> bool:
        """Advance once (no waiting); True when :attr:`state` changed or the driver finished."""
        if self.finished:
            return False
        now = time.monotonic() if now is None else now
        before = self.state
        self._collect_state(now)
        self._collect_change(now)
        if self._refused_at is not None:
            self._refused(now)
        else:
            self._advance(now)
        return self.finished or self.state != before

    def _answered(self, label: str) -> None:
        self.state, self.answered_at = label, time.time()
        self._answered_mono = time.monotonic()

    def _collect_state(self, now: float) -> None:
        future = self._get_future
        if future is None:
            return
        if future.done():
            self._get_future = None
            result = future.result()
            if result is not None:
                self._answered(result.current_state.label)
        elif now - self._get_sent > self.retry:
            self._get.remove_pending_request(future)     # went to nobody: ask again
            self._get_future = None

    def _collect_change(self, now: float) -> None:
        future = self._change_future
        if future is None:
            return
        if future.done():
            self._change_future = None
            result = future.result()
            if result is None:
                return
            if result.success:
                self._answered(_GOAL_STATES[self._transition])
                self._transition = None
                self._since = now
            else:
                self._refused_at = now          # why: the node's error, or a repeated request
                self._ask_state(now)

    def _ask_state(self, now: float) -> None:
        if self._get_future is None and self._get.service_is_ready():
            self._get_future = self._get.call_async(GetState.Request())
            self._get_sent = now
            self.tries += 1

    def _send(self, transition: int, now: float) -> None:
        if not self._change.service_is_ready():
            return
        if self._change_future is not None:
            self._change.remove_pending_request(self._change_future)
        request = ChangeState.Request()
        request.transition.id = transition
        self._change_future = self._change.call_async(request)
        self._change_sent = now
        self.tries += 1
        if self._transition != transition:
            self._since = now
            LOG.info('%s: %sing', self.name, self._NAMES[transition][:-1])
        self._transition, self._from = transition, self.state

    def _refused(self, now: float) -> None:
        """
        Handle a ``success`` false: fail with the node's reason unless it is there already.

        A transition sent again (its first request seemed lost) is refused by a node that
        took the first one: the state it answers after the refusal tells.
        """
        error = self.client.errors.get(self.name)
        answered = self._answered_mono >= self._refused_at
        if answered and self.state == _GOAL_STATES[self._transition]:
            self._refused_at, self._transition = None, None
            self._since = now
        elif error or (answered and now - self._refused_at > 0.5) \
                or now - self._refused_at > 2 * max(0.5, self.retry):
            self._fail(error or 'the transition failed (see the node log)')
        else:
            self._ask_state(now)

    def _fail(self, reason: str) -> None:
        self.error = reason
        self.failed_transition = self._NAMES.get(self._transition, 'configure')
        self._refused_at = None

    def _advance(self, now: float) -> None:
        waited = now - self._since
        if self._transition is not None:
            if self.state == _GOAL_STATES[self._transition]:
                self._transition = None         # its answer was lost, the node is there
                self._since = now
                if self._change_future is not None:
                    self._change.remove_pending_request(self._change_future)
                    self._change_future = None
            else:
                if waited > self.timeout:
                    self._fail(f'{self.name}/change_state: {self._NAMES[self._transition]} '
                               f'not done within {self.timeout:.0f} s (last answered state '
                               f'{self.state or "none"}, {self.tries} requests)')
                    return
                if now - self._change_sent > self.retry:
                    if self._get_future is None and self.state == self._from \
                            and self._answered_mono > self._change_sent:
                        self._send(self._transition, now)   # the request went to nobody
                    elif now - self._get_sent > self.retry:
                        self._ask_state(now)
                return
        if self.state == self.target:
            self.done = True
            return
        step = self._NEXT.get((self.state, self.target)) if self.state else None
        if step is not None and self._get_future is None:
            self._send(step, now)
            return
        if waited > self.timeout:
            self._fail(f'{self.name} did not answer get_state within {self.timeout:.0f} s '
                       f'({self.tries} requests)' if self.state is None else
                       f'{self.name} stays {self.state!r}, cannot reach {self.target!r}')
            return
        self._ask_state(now)        # no answer yet, or a transitional state: ask (again)


def _node_name(name: str, ros_args: Sequence[str]) -> str:
    """Return node ``name`` as ``ros_args`` rename it (``__node:=`` / ``__name:=``)."""
    for arg in ros_args:
        for key in ('__node:=', '__name:='):
            if arg.startswith(key):
                name = arg[len(key):]
    return name


def _namespace(ros_args: Sequence[str]) -> str:
    """Return the ``__ns:=`` remapping among ``ros_args`` ('' = none)."""
    ns = ''
    for arg in ros_args:
        if arg.startswith('__ns:='):
            ns = arg[len('__ns:='):]
    return ns if not ns or ns.startswith('/') else '/' + ns


class Supervisor:
    """Starts node processes, watches them, restarts them with backoff, stops them together."""

    def __init__(self, config: BringupConfig, extra_ros_args: Sequence[str] = (),
                 env: dict | None = None, log_dir: Path | None = None) -> None:
        self.config = config
        self.log_dir = log_dir
        self.extra_ros_args = tuple(extra_ros_args)
        self.env = dict(os.environ if env is None else env)
        self.procs: dict[str, subprocess.Popen] = {}
        self.nodes: dict[str, NodeState] = {n: NodeState() for n in config.nodes}
        self.failed: dict[str, int] = {}
        self.start_times: dict[str, list[float]] = {n: [] for n in config.nodes}
        self._stopping = False
        self._lifecycle: LifecycleClient | None = None
        self._drivers: dict[str, LifecycleDriver] = {}      # managed: this process's driver
        self._left: dict[str, tuple[str, str, float]] = {}  # being left down: state, why, kill
        self._queue: list[str] = []         # managed nodes whose first bring-up waits its turn
        self._hung: set[str] = set()        # killed for not coming up within ready_timeout
        #: starts are watched (``ready_timeout``; a node without /rosout has nothing to see)
        self._watch_starts = bool(config.ready_timeout) and \
            '--disable-rosout-logs' not in self.extra_ros_args
        self._old_gids: dict[str, set] = {}  # /rosout writers of earlier processes, per node
        self._ready_checked = 0.0
        #: Returns True when bringup is asked to stop (checked while waiting for nodes).
        self.interrupted: Callable[[], bool] = lambda: False

    def start(self) -> None:
        """
        Start every configured node, then configure and activate the managed ones.

        The managed nodes are brought up one after the other in the configured order; the
        processes are watched meanwhile (:meth:`poll`: a node that dies is seen and
        respawned). Returns when every first bring-up finished (or bringup is interrupted).
        """
        for name in self.config.nodes:
            self._spawn(name)
        self._changed()
        self._queue = [n for n in self.config.nodes if self.config.managed(n)]
        while self._queue and not self.interrupted() and self.poll():
            self.wait(0.05)

    def wait(self, seconds: float) -> None:
        """Let ``seconds`` pass, answering the managed nodes meanwhile (the loop's pause)."""
        if self._lifecycle is not None:
            self._lifecycle.spin(seconds)
        else:
            time.sleep(seconds)

    # -- lifecycle ---------------------------------------------------------------------------
    def _client(self) -> LifecycleClient:
        if self._lifecycle is None:
            self._lifecycle = LifecycleClient(self.env, _namespace(self.extra_ros_args))
        return self._lifecycle

    def _drive(self, name: str, target: str = 'active') -> LifecycleDriver:
        """Start driving the running process of ``name`` to ``target`` (fresh clients)."""
        self._forget_driver(name)
        driver = self._drivers[name] = LifecycleDriver(
            self._client(), name, target, self.config.lifecycle_timeout,
            self.config.lifecycle_retry)
        return driver

    def _forget_driver(self, name: str) -> None:
        driver = self._drivers.pop(name, None)
        if driver is not None:
            driver.close()

    def _advance_lifecycles(self) -> bool:
        """Start the next queued first bring-up, step every driver; True when a state changed."""
        while self._queue:
            head = self._queue[0]
            driver = self._drivers.get(head)
            if driver is None and head in self.procs and head not in self._left \
                    and not self._stopping:
                self._drive(head)
                break
            if driver is not None and not driver.finished:
                break
            self._queue.pop(0)
        changed = False
        for name, driver in list(self._drivers.items()):
            if driver.finished or not driver.step():
                continue
            st = self.nodes[name]
            st.lifecycle, st.lifecycle_at = driver.state, driver.answered_at
            changed = True
            if driver.done:
                LOG.info('%s: %s, answered by pid %s, %.1f s after it was started (%d '
                         'requests)', name, driver.state, st.pid,
                         time.monotonic() - self.start_times[name][-1], driver.tries)
            elif driver.error and driver.state is None and st.ready_at is None \
                    and self._watch_starts:
                self._kill_hung(name, 'it never answered get_state and is not in the ROS '
                                f'graph {time.monotonic() - self.start_times[name][-1]:.0f} s '
                                'after it was started')
            elif driver.error:
                self._left_down(name, f'{driver.failed_transition}_failed'
                                if driver.failed_transition != 'deactivate'
                                else 'activate_failed', driver.error)
        return changed

    def _left_down(self, name: str, state: str, reason: str) -> None:
        """Stop node ``name`` (SIGINT now, SIGKILL after ``grace_s``; :meth:`poll` reaps it)."""
        what = 'configure' if state == 'configure_failed' else 'activate'
        LOG.error('%s failed to %s: %s; it is left down, the other nodes keep running', name,
                  what, reason)
        proc = self.procs[name]
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        self._left[name] = (state, reason, time.monotonic() + self.config.grace_s)

    def _reap_left_down(self, name: str, code: int) -> None:
        state, reason, _ = self._left.pop(name)
        self.procs.pop(name)
        self._forget_driver(name)
        st = self.nodes[name]
        st.state, st.reason, st.pid, st.last_exit_code = state, reason, None, code
        st.lifecycle, st.lifecycle_at = None, None

    def _deactivate_all(self) -> None:
        """Deactivate the active managed nodes, the last started first."""
        for name in reversed(self.config.nodes):
            st = self.nodes[name]
            proc = self.procs.get(name)
            # 'active', or not yet answered (an activation whose reply is still on its way
            # on a loaded machine): the driver asks the node itself first
            if st.lifecycle in ('unconfigured', 'inactive', 'finalized') or proc is None \
                    or proc.poll() is not None or name in self._left \
                    or not self.config.managed(name):
                continue
            LOG.info('deactivating %s', name)
            driver = self._drive(name, 'inactive')
            while not driver.finished and proc.poll() is None:
                driver.step()
                self._lifecycle.spin(0.05)
            if driver.done:
                st.lifecycle, st.lifecycle_at = driver.state, driver.answered_at
            else:
                LOG.warning('%s did not deactivate: %s (it is stopped anyway)', name,
                            driver.error or 'the process exited')

    def _spawn(self, name: str) -> None:
        cmd = node_command(name, self.config, self.extra_ros_args)
        st = self.nodes[name]
        LOG.info('starting %s%s', name, f' (restart {st.starts})' if st.starts else '')
        out = None
        if self.log_dir is not None:
            out = open(Path(self.log_dir) / f'{name}.log', 'ab')
        self.procs[name] = subprocess.Popen(cmd, env=self.env, stdout=out,
                                            stderr=subprocess.STDOUT if out else None)
        if out is not None:
            out.close()
        st.state, st.pid = 'running', self.procs[name].pid
        st.starts += 1
        st.ready_at = st.up_after = None
        self.start_times[name].append(time.monotonic())
        if self._watch_starts:
            # a killed process stays in the ROS graph for a while: only a /rosout writer that
            # was not there before this start is the new process
            self._old_gids[name] = self._rosout_writers(name)

    def exited(self) -> dict[str, int]:
        """Nodes that have exited so far, with their exit codes."""
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def status(self) -> dict:
        """State of every node (what ``status_file`` holds)."""
        now = time.monotonic()
        return {'nodes': {n: st.report(now) for n, st in self.nodes.items()},
                'given_up': sorted(n for n, st in self.nodes.items() if st.state == 'given_up'),
                'configure_failed': sorted(n for n, st in self.nodes.items()
                                           if st.state in ('configure_failed',
                                                           'activate_failed')),
                'failed': dict(self.failed)}

    def _changed(self) -> None:
        text = json.dumps(self.status(), sort_keys=True)
        LOG.info('status %s', text)
        if self.config.status_file:
            path = Path(self.config.status_file)
            tmp = path.with_name(path.name + '.tmp')
            try:
                tmp.write_text(text + '\n', encoding='utf-8')
                os.replace(tmp, path)
            except OSError as exc:
                LOG.error('cannot write status file %s: %s', path, exc)

    def _on_exit(self, name: str, code: int) -> None:
        st = self.nodes[name]
        st.last_exit_code, st.pid = code, None
        st.lifecycle, st.lifecycle_at = None, None
        self.procs.pop(name)
        self._forget_driver(name)
        if code == 0 or self._stopping:
            st.state = 'exited'
            LOG.info('%s exited with code %d', name, code)
            return
        if name in self._hung:
            self._hung.discard(name)
            LOG.error('%s was killed: it did not come up within %.0f s', name,
                      self.config.ready_timeout)
        else:
            LOG.error('%s exited with code %d', name, code)
        self.failed[name] = code
        if code < 0:
            # killed: its Fast DDS shared-memory files stay behind (a port file left half made
            # can keep any new node from starting); what ``fastdds shm clean`` does, for the
            # files no live process maps or locks (earlier kills' whose peers have gone)
            removed = remove_leftovers()
            if removed:
                LOG.info('removed %d Fast DDS shared-memory files %s left', len(removed), name)
        if not self.config.respawn:
            st.state = 'exited'
            return
        now = time.monotonic()
        window = self.config.respawn_window
        st.restart_times = [t for t in st.restart_times if now - t <= window]
        recent = len(st.restart_times)
        if recent >= self.config.max_restarts:
            st.state = 'given_up'
            LOG.error('%s keeps failing: %d restarts within %.0f s (max_restarts %d), last exit '
                      'code %d; it is left down, the other nodes keep running', name, recent,
                      window, self.config.max_restarts, code)
            return
        delay = self.config.restart_delay(recent)
        st.state, st.next_start = 'waiting', now + delay
        st.restart_times.append(st.next_start)
        st.delays.append(delay)
        LOG.warning('%s: restart %d of at most %d within %.0f s in %.2f s', name, recent + 1,
                    self.config.max_restarts, window, delay)

    def poll(self) -> bool:
        """
        Check the nodes once, without waiting; returns False when none is running or waiting.

        Reaps exited processes, starts the due restarts, and advances every managed node's
        :class:`LifecycleDriver` one step (a restarted managed node is driven back to
        ``active`` while the others are watched).
        """
        changed = False
        now = time.monotonic()
        for name, proc in list(self.procs.items()):
            code = proc.poll()
            if code is not None and name in self._left:
                self._reap_left_down(name, code)
                changed = True
            elif code is not None:
                self._on_exit(name, code)
                changed = True
            elif name in self._left and now > self._left[name][2]:
                LOG.warning('%s did not stop within %.0f s: killing it', name,
                            self.config.grace_s)
                proc.kill()
        for name, st in self.nodes.items():
            if st.state == 'waiting' and not self._stopping and now >= st.next_start:
                self._spawn(name)
                self._changed()
                if self.config.managed(name) and name not in self._queue:
                    self._drive(name)
        if self._advance_lifecycles():
            changed = True
        if self._check_ready():
            changed = True
        if changed:
            self._changed()
        return any(st.state in ('running', 'waiting') for st in self.nodes.values())

    def _rosout_infos(self) -> list:
        """Return the ROS graph's ``/rosout`` writers (one graph query)."""
        return self._client().node.get_publishers_info_by_topic('/rosout')

    def _rosout_writers(self, name: str, infos: list | None = None) -> set:
        """Return the gids of node ``name``'s ``/rosout`` writers (``infos``: of one query)."""
        nname = _node_name(name, self.extra_ros_args)
        ns = _namespace(self.extra_ros_args) or '/'
        return {bytes(info.endpoint_gid)
                for info in (self._rosout_infos() if infos is None else infos)
                if info.node_name == nname and info.node_namespace == ns}

    def _check_ready(self) -> bool:
        """
        Mark the started processes that came up; kill those past ``ready_timeout``.

        Up: a ``/rosout`` writer of the node's name that was not in the graph before this
        process started (every rclpy node has one). Checked every
        :data:`READY_CHECK_PERIOD` s. A process killed here exits with SIGKILL's code and
        :meth:`poll` restarts it as any node that died (``respawn``). True when a state changed.
        """
        timeout = self.config.ready_timeout
        if not self._watch_starts or self._stopping:
            return False
        pending = [n for n, p in self.procs.items() if self.nodes[n].ready_at is None
                   and n not in self._left and p.poll() is None]
        now = time.monotonic()
        if not pending or now - self._ready_checked < READY_CHECK_PERIOD:
            return False
        self._ready_checked = now
        changed = False
        infos = self._rosout_infos()        # one graph query for every pending node
        for name in pending:
            st = self.nodes[name]
            since = now - self.start_times[name][-1]
            if self._rosout_writers(name, infos) - self._old_gids.get(name, set()):
                st.ready_at, st.up_after = time.time(), since
                LOG.info('%s is up (in the ROS graph) %.1f s after it was started', name, since)
                changed = True
            elif since > timeout:
                self._kill_hung(name, f'it is not in the ROS graph {since:.0f} s after it was '
                                'started (ready_timeout)')
                changed = True
        return changed

    def _kill_hung(self, name: str, why: str) -> None:
        """Kill a process taken for hung while it starts; :meth:`poll` restarts it."""
        st = self.nodes[name]
        LOG.error('%s (pid %s): %s; taken for hung while it starts, killing it', name, st.pid,
                  why)
        st.hung += 1
        self._hung.add(name)
        self._forget_driver(name)
        self.procs[name].kill()

    def stop(self, sig: int = signal.SIGINT) -> None:
        """Deactivate the managed nodes, signal every node, wait ``grace_s``, kill the rest."""
        self._stopping = True
        if self._lifecycle is not None:
            self._deactivate_all()
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(sig)
        deadline = time.monotonic() + self.config.grace_s
        for name, proc in self.procs.items():
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                LOG.warning('%s did not stop within %.0f s: killing it', name,
                            self.config.grace_s)
                proc.kill()
                proc.wait(5)
            if proc.returncode not in (0, -signal.SIGINT, -signal.SIGTERM, 130, 143):
                self.failed.setdefault(name, proc.returncode)
            st = self.nodes[name]
            st.state, st.pid, st.last_exit_code = 'exited', None, proc.returncode
            if name in self._left:
                st.state, st.reason = self._left.pop(name)[:2]
                st.lifecycle, st.lifecycle_at = None, None
        for name in list(self._drivers):
            self._forget_driver(name)
        for st in self.nodes.values():
            if st.state == 'waiting':
                st.state = 'exited'
            if st.state == 'exited':
                st.lifecycle, st.lifecycle_at = None, None
        self.procs.clear()
        if self._lifecycle is not None:
            self._lifecycle.close()
            self._lifecycle = None
        self._changed()


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``bringup`` console script."""
    parser = argparse.ArgumentParser(prog='bringup', description=__doc__.splitlines()[0])
    parser.add_argument('--config', help='bringup YAML (default: the bundled one)')
    parser.add_argument('--nodes', help='comma-separated node list overriding the config')
    parser.add_argument('--params-file', action='append', default=[],
                        help='extra ROS parameter file for every node (repeatable)')
    parser.add_argument('--scene-file', help='scene YAML for every node')
    parser.add_argument('--status-file', help='JSON file with the state of every node')
    parser.add_argument('--mock-controller', action='store_true',
                        help='also start mock_ur_controller (no robot: it executes the '
                             'trajectories and publishes joint_states)')
    args, ros_args = parser.parse_known_args(argv)
    logging.basicConfig(level=logging.INFO, format='[bringup] %(levelname)s %(message)s')
    try:
        config = BringupConfig.load(args.config)
        if args.nodes or args.params_file or args.scene_file or args.status_file \
                or args.mock_controller:
            config = dataclasses.replace(
                config, nodes=tuple(args.nodes.split(',')) if args.nodes else config.nodes,
                params_files=config.params_files + tuple(args.params_file),
                scene_file=args.scene_file or config.scene_file,
                status_file=args.status_file or config.status_file,
                mock_controller=args.mock_controller or config.mock_controller)
    except ConfigError as exc:
        print(f'bringup: error: {exc}', file=sys.stderr)
        return 2
    if ros_args and ros_args[0] == '--ros-args':
        ros_args = ros_args[1:]
    sup = Supervisor(config, ros_args)
    stop_signal: list[int] = []

    def _on_signal(signum, _frame):
        stop_signal.append(signum)

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    sup.interrupted = lambda: bool(stop_signal)
    try:
        sup.start()
        while not stop_signal and sup.poll():
            sup.wait(0.2)
    finally:
        sup.stop(stop_signal[0] if stop_signal else signal.SIGINT)
    status = sup.status()
    if status['given_up']:
        LOG.error('nodes left down after repeated failures: %s', status['given_up'])
    if status['configure_failed']:
        LOG.error('nodes left down, they failed to configure or activate: %s',
                  {n: status['nodes'][n]['reason'] for n in status['configure_failed']})
        return 1
    if sup.failed:
        LOG.error('nodes that failed: %s', sup.failed)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
