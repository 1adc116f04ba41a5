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
``--status-file``, written there as JSON.

Managed nodes (:data:`MANAGED_NODES`: ``costmap_publisher``, ``stomp_planner``,
``session_recorder``, rclpy lifecycle nodes) are started with ``autostart:=false`` and driven
through their ``<node>/change_state`` service (``lifecycle_msgs/srv/ChangeState``), as nav2's
lifecycle manager does: configure, then activate, one node after the other in the configured
order (waiting at most ``lifecycle_timeout`` s for each service and transition). A node that
fails to configure (or to activate) is reported (log error with the node's own reason, read
from ``/rosout``; state ``configure_failed`` / ``activate_failed`` and ``reason`` in the
status, its name in ``configure_failed``), stopped and left down; the other nodes keep
running, and ``bringup`` exits 1 when it stops. On shutdown the active managed nodes are
deactivated first (in reverse order: the planner cancels its running goal with a final
status, the recorder finalizes its bag), then every node is signalled. A respawned managed node
is configured and activated again. ``manage_lifecycle: false`` lets the managed nodes
configure and activate themselves (their ``autostart``) instead.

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
from typing import Any, Callable, Sequence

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
from hacoll_ros.core.scene import default_config_dir
from hacoll_ros.node_table import MANAGED, MOCK_CONTROLLER as MOCK_CONTROLLER_NODE, node, \
    NODE_NAMES

LOG = logging.getLogger('bringup')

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
        Seconds to wait for a managed node's ``change_state`` service and for each
        transition (> 0).
    mock_controller
        Also start :data:`MOCK_CONTROLLER` (``mock_ur_controller``, first), the UR cell
        without a robot: it executes the planner's trajectories and publishes
        ``joint_states``. Off by default: on a real cell ``ur_robot_driver`` owns those topics.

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
    mock_controller: bool = False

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
                        'respawn_window', 'lifecycle_timeout'):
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
    lifecycle: str | None = None        # managed nodes: unconfigured | inactive | active
    reason: str = ''                    # why a managed node failed to configure or activate
    pid: int | None = None
    starts: int = 0
    last_exit_code: int | None = None
    restart_times: list[float] = dataclasses.field(default_factory=list)  # monotonic
    delays: list[float] = dataclasses.field(default_factory=list)         # scheduled, s
    next_start: float = 0.0             # monotonic time of the next start while waiting

    def report(self, now: float) -> dict:
        """JSON-ready view (``next_start_in`` in s while waiting)."""
        return {'state': self.state, 'pid': self.pid, 'starts': self.starts,
                'restarts': max(0, self.starts - 1), 'last_exit_code': self.last_exit_code,
                'delays': [round(d, 3) for d in self.delays],
                'next_start_in': round(max(0.0, self.next_start - now), 3)
                if self.state == 'waiting' else None,
                'lifecycle': self.lifecycle, 'reason': self.reason}


class LifecycleClient:
    """
    Calls ``<node>/change_state`` of the managed nodes from an rclpy node of its own context.

    The context is private (the process may use the default one, as ``hacoll demo`` does) and
    installs no signal handlers (bringup has its own). The last ERROR each node logged on
    ``/rosout`` is kept, to give the reason of a failed transition.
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
        self._clients: dict[str, Any] = {}
        self._used: set[str] = set()
        self.node.create_subscription(Log, '/rosout', self._on_log, QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL))

    def _on_log(self, msg: Log) -> None:
        if msg.level >= Log.ERROR:
            self.errors[msg.name.rsplit('.', 1)[-1]] = msg.msg

    def spin(self, seconds: float) -> None:
        """Process callbacks (the /rosout subscription) for ``seconds``."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, deadline - time.monotonic())))

    def change_state(self, name: str, transition: int, timeout: float,
                     alive: Callable[[], bool]) -> str | None:
        """
        Trigger ``transition`` on node ``name``; '' on success, else why it failed.

        Waits up to ``timeout`` s for the service and as long for the answer, while
        ``alive()`` is true (the process runs, bringup is not interrupted).
        """
        service = f'{self.namespace}/{name}/change_state'
        self.errors.pop(name, None)         # an error of an earlier run is not the reason
        client = self._ready_client(ChangeState, service, timeout, alive)
        if isinstance(client, str):
            return client
        request = ChangeState.Request()
        request.transition.id = transition
        answer = self._call(client, request, timeout, alive)
        if answer is None:
            # the answer may be lost (response path not matched yet): ask for the state
            state = self._state(name, min(timeout, 10.0), alive)
            if state == _GOAL_STATES.get(transition):
                return ''
            return (f'{service} did not answer within {timeout:.0f} s (state '
                    f'{state or "unknown"})' if alive() else
                    'the node exited or bringup was interrupted')
        if answer.success:
            return ''
        self.spin(0.5)                      # the node's error message on /rosout
        return self.errors.get(name) or 'the transition failed (see the node log)'

    def _ready_client(self, srv_type, service: str, timeout: float,
                      alive: Callable[[], bool]):
        """
        Return the client of ``service`` once it is ready (or why not, as a string).

        Clients are kept per service: ``service_is_ready`` only says the request path
        matched; a first call waits 0.3 s more so that the answer is not lost.
        """
        client = self._clients.get(service)
        if client is None:
            client = self._clients[service] = self.node.create_client(srv_type, service)
        deadline = time.monotonic() + timeout
        fresh = not client.service_is_ready()
        while not client.service_is_ready():
            if not alive():
                return 'the node exited or bringup was interrupted'
            if time.monotonic() > deadline:
                return f'{service} did not appear within {timeout:.0f} s'
            self.spin(0.1)
        if fresh or service not in self._used:
            self.spin(0.3)
            self._used.add(service)
        return client

    def _call(self, client, request, timeout: float, alive: Callable[[], bool]):
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline or not alive():
                client.remove_pending_request(future)
                return None
            self.executor.spin_once(timeout_sec=0.05)
        return future.result()

    def _state(self, name: str, timeout: float, alive: Callable[[], bool]) -> str:
        client = self._ready_client(GetState, f'{self.namespace}/{name}/get_state', timeout,
                                    alive)
        if isinstance(client, str):
            return ''
        answer = self._call(client, GetState.Request(), timeout, alive)
        return answer.current_state.label if answer is not None else ''

    def close(self) -> None:
        """Destroy the node and shut the private context down."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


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
        #: Returns True when bringup is asked to stop (checked while waiting for nodes).
        self.interrupted: Callable[[], bool] = lambda: False

    def start(self) -> None:
        """Start every configured node, then configure and activate the managed ones."""
        for name in self.config.nodes:
            self._spawn(name)
        self._changed()
        for name in self.config.nodes:
            if self.config.managed(name):
                self._bring_up(name)

    # -- lifecycle ---------------------------------------------------------------------------
    def _client(self) -> LifecycleClient:
        if self._lifecycle is None:
            self._lifecycle = LifecycleClient(self.env, _namespace(self.extra_ros_args))
        return self._lifecycle

    def _alive(self, name: str) -> Callable[[], bool]:
        def alive() -> bool:
            proc = self.procs.get(name)
            return proc is not None and proc.poll() is None and not self.interrupted()
        return alive

    def _bring_up(self, name: str) -> None:
        """Configure, then activate node ``name``; report and stop it when either fails."""
        st = self.nodes[name]
        st.lifecycle, st.reason = 'unconfigured', ''
        for transition, done, failed in ((Transition.TRANSITION_CONFIGURE, 'inactive',
                                          'configure_failed'),
                                         (Transition.TRANSITION_ACTIVATE, 'active',
                                          'activate_failed')):
            if self._stopping or name not in self.procs:
                return
            LOG.info('%s: %s', name, 'configuring' if done == 'inactive' else 'activating')
            error = self._client().change_state(name, transition, self.config.lifecycle_timeout,
                                                self._alive(name))
            if not self._alive(name)():
                return                  # exited (poll() handles it) or interrupted
            if error:
                self._left_down(name, failed, error)
                return
            st.lifecycle = done
            self._changed()

    def _left_down(self, name: str, state: str, reason: str) -> None:
        st = self.nodes[name]
        what = 'configure' if state == 'configure_failed' else 'activate'
        LOG.error('%s failed to %s: %s; it is left down, the other nodes keep running', name,
                  what, reason)
        proc = self.procs.pop(name)
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(self.config.grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        st.state, st.reason, st.pid, st.last_exit_code = state, reason, None, proc.returncode
        self._changed()

    def _deactivate_all(self) -> None:
        """Deactivate the active managed nodes, the last started first."""
        for name in reversed(self.config.nodes):
            st = self.nodes[name]
            proc = self.procs.get(name)
            if st.lifecycle != 'active' or proc is None or proc.poll() is not None:
                continue
            LOG.info('deactivating %s', name)
            error = self._client().change_state(
                name, Transition.TRANSITION_DEACTIVATE, self.config.lifecycle_timeout,
                lambda proc=proc: proc.poll() is None)
            if error:
                LOG.warning('%s did not deactivate: %s (it is stopped anyway)', name, error)
            else:
                st.lifecycle = 'inactive'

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
        self.start_times[name].append(time.monotonic())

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
        self.procs.pop(name)
        if code == 0 or self._stopping:
            st.state = 'exited'
            LOG.info('%s exited with code %d', name, code)
            return
        LOG.error('%s exited with code %d', name, code)
        self.failed[name] = code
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
        """Check the nodes once; returns False when no node is running or waiting."""
        changed = False
        for name, proc in list(self.procs.items()):
            code = proc.poll()
            if code is not None:
                self._on_exit(name, code)
                changed = True
        now = time.monotonic()
        for name, st in self.nodes.items():
            if st.state == 'waiting' and not self._stopping and now >= st.next_start:
                self._spawn(name)
                self._changed()
                if self.config.managed(name):
                    self._bring_up(name)
        if changed:
            self._changed()
        return any(st.state in ('running', 'waiting') for st in self.nodes.values())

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
        for st in self.nodes.values():
            if st.state == 'waiting':
                st.state = 'exited'
            if st.state == 'exited':
                st.lifecycle = None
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
            time.sleep(0.2)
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
