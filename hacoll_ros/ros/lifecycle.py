"""
Managed (lifecycle) nodes as nav2's servers: configure, activate, deactivate, cleanup, shutdown.

:class:`ManagedNode` is an ``rclpy.lifecycle.LifecycleNode`` with what the suite's managed
nodes (``costmap_publisher``, ``stomp_planner``, ``session_recorder``) share:

- the parameter ``autostart`` (default true, as nav2's lifecycle manager's ``autostart``):
  the node configures and activates itself at start, so ``ros2 run`` and every command work
  as with a plain node; a start-up error (a bad scene file) then ends the process with exit
  code 1 and the one-line reason, as before. With ``autostart`` false the node waits in
  ``unconfigured`` for ``~/change_state`` (``lifecycle_msgs/srv/ChangeState``), e.g. from
  ``bringup``; a configure that fails returns FAILURE (the node stays ``unconfigured``) and
  logs the reason as an error;
- :meth:`ManagedNode.transition` turns a :class:`~hacoll_ros.core.errors.HacollError` (or any
  exception) raised in a transition into FAILURE with the reason logged, instead of rclpy's
  silent ERROR;
- :meth:`ManagedNode.mark_entities` / :meth:`ManagedNode.release_entities`: what a node
  creates in ``on_configure`` (publishers, subscriptions, services, timers, clients) is
  destroyed again in ``on_cleanup`` without listing it twice. What the subclass makes in
  ``__init__`` before :meth:`ManagedNode.start` (the ``/diagnostics`` publisher and timer of
  :class:`~hacoll_ros.ros.diagnostics.NodeDiagnostics`) is not released and works in every
  state;
- :meth:`ManagedNode.lifecycle_counters` / :meth:`ManagedNode.lifecycle_message`: the
  ``/diagnostics`` counters carry the key ``lifecycle_state`` and an OK message says when the
  node is not active (the level rules are the node's, unchanged).
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

from lifecycle_msgs.msg import State
from lifecycle_msgs.srv import ChangeState
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.lifecycle.publisher import LifecyclePublisher
from rcl_interfaces.msg import ParameterDescriptor

from hacoll_ros.core.errors import HacollError

RCLError = rclpy_implementation.RCLError
SUCCESS = TransitionCallbackReturn.SUCCESS
FAILURE = TransitionCallbackReturn.FAILURE

#: lifecycle_msgs State ids -> labels of the primary states.
STATE_LABELS = {State.PRIMARY_STATE_UNKNOWN: 'unknown',
                State.PRIMARY_STATE_UNCONFIGURED: 'unconfigured',
                State.PRIMARY_STATE_INACTIVE: 'inactive',
                State.PRIMARY_STATE_ACTIVE: 'active',
                State.PRIMARY_STATE_FINALIZED: 'finalized'}


class ManagedNode(LifecycleNode):
    """A LifecycleNode with ``autostart``, failing transitions that say why, and cleanup."""

    def __init__(self, node_name: str) -> None:
        super().__init__(node_name)
        self.autostart = bool(self.declare_parameter(
            'autostart', True, ParameterDescriptor(
                description='configure and activate at start (false: wait in unconfigured '
                            'for ~/change_state, e.g. from bringup)',
                read_only=True)).value)
        self._starting = False
        self._baseline: tuple[list, ...] | None = None
        self.last_transition_error = ''
        service = self._service_change_state
        service.callback = self._guarded_change_state(service.callback)

    def _guarded_change_state(self, handle: Callable) -> Callable:
        """
        Wrap rclpy's ``~/change_state`` handler: a transition the state does not allow.

        rclpy raises RCLError from the service callback (which ends the executor, i.e. the
        node); here the request gets ``success`` false and a warning names the state.
        """
        def change_state(request: ChangeState.Request, response: ChangeState.Response
                         ) -> ChangeState.Response:
            state = self.lifecycle_state
            try:
                return handle(request, response)
            except RCLError as exc:
                self.get_logger().warning(
                    f'transition {request.transition.label or request.transition.id} refused '
                    f'in state {state!r}: {exc}')
                response.success = False
                return response
        return change_state

    # -- state -------------------------------------------------------------------------------
    @property
    def lifecycle_state(self) -> str:
        """Label of the current state: unconfigured, inactive, active, finalized, ..."""
        return str(self._state_machine.current_state[1])

    def lifecycle_counters(self, counters: Callable[[], Mapping[str, Any]]
                           ) -> Callable[[], dict[str, Any]]:
        """Wrap a ``/diagnostics`` counters callable: add ``lifecycle_state``."""
        def with_state() -> dict[str, Any]:
            return {**counters(), 'lifecycle_state': self.lifecycle_state}
        return with_state

    def lifecycle_message(self, ok_message: str | Callable[[Mapping[str, Any]], str]
                          ) -> Callable[[Mapping[str, Any]], str]:
        """Wrap a ``/diagnostics`` OK message: it names the state when not ``active``."""
        def message(counters: Mapping[str, Any]) -> str:
            text = ok_message(counters) if callable(ok_message) else ok_message
            state = counters.get('lifecycle_state', self.lifecycle_state)
            return text if state == 'active' else f'{state} (lifecycle): {text}'
        return message

    def start(self) -> None:
        """
        With ``autostart``: configure and activate now; raise the configure error, if any.

        Call it at the end of the subclass ``__init__``. Without ``autostart`` it only logs
        that the node waits for ``~/change_state``.
        """
        if not self.autostart:
            self.get_logger().info('autostart is false: unconfigured, waiting for '
                                   '~/change_state (configure, then activate)')
            return
        self._starting = True
        try:
            for step, trigger in (('configure', self.trigger_configure),
                                  ('activate', self.trigger_activate)):
                if trigger() != SUCCESS:
                    raise HacollError(self.last_transition_error or f'{step} failed')
        finally:
            self._starting = False

    def transition(self, what: str, work: Callable[[], None],
                   undo: Callable[[], None] | None = None) -> TransitionCallbackReturn:
        """
        Run the transition ``work``; SUCCESS, or FAILURE with the reason logged and kept.

        On failure ``undo`` (e.g. :meth:`release_entities`) runs first. During autostart
        the reason is not logged here: :meth:`start` raises it and ``run_node`` prints it as
        the one start-up error line. Any other exception is logged with its type.
        """
        try:
            work()
        except Exception as exc:  # noqa: BLE001 - a failed transition must say why
            reason = str(exc) if isinstance(exc, HacollError) else f'{exc!r}'
            self.last_transition_error = reason
            if undo is not None:
                try:
                    undo()
                except Exception as undo_exc:  # noqa: BLE001 - keep the first reason
                    self.get_logger().error(f'undoing {what} failed: {undo_exc!r}')
            if not self._starting:
                self.get_logger().error(f'{what} failed: {reason}')
            return FAILURE
        self.last_transition_error = ''
        return SUCCESS

    # -- entities made in on_configure --------------------------------------------------------
    def _entities(self) -> tuple[list, ...]:
        return (list(self.publishers), list(self.subscriptions), list(self.services),
                list(self.timers), list(self.clients))

    def mark_entities(self) -> None:
        """Remember the entities that exist now (call first in ``on_configure``)."""
        self._baseline = self._entities()

    def release_entities(self) -> None:
        """Destroy every publisher, subscription, service, timer, client made since the mark."""
        if self._baseline is None:
            return
        destroy = (self._destroy_publisher, self.destroy_subscription, self.destroy_service,
                   self.destroy_timer, self.destroy_client)
        for kind, before, kill in zip(self._entities(), self._baseline, destroy):
            for entity in kind:
                if not any(entity is old for old in before):
                    kill(entity)
        self._baseline = None

    def _destroy_publisher(self, publisher) -> None:
        if isinstance(publisher, LifecyclePublisher):
            self.destroy_lifecycle_publisher(publisher)
        else:
            self.destroy_publisher(publisher)

    # -- default transitions -----------------------------------------------------------------
    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Deactivate and clean up from whatever state the node is in."""
        if state.label == 'active':
            self.on_deactivate(state)
        if state.label in ('active', 'inactive'):
            self.on_cleanup(state)
        return SUCCESS
