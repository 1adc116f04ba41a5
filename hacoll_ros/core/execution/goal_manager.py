"""
Goal bookkeeping of an action-style server: ids, a one-slot queue, preemption, cancel, shutdown.

A pure-Python, thread-safe model of what ``stomp_planner`` does with its goals (the node only
translates messages into :class:`Goal` objects and statuses into messages):

- every goal gets a fresh id (1, 2, ...) and, after :meth:`GoalManager.submit`, an ``accepted``
  status, then exactly ONE final status (``succeeded``, ``failed`` or ``canceled``) with a
  reason, whatever happens (preemption, cancel, shutdown, an exception in the worker);
- a new goal preempts the running one (its final status is ``canceled``, reason
  ``preempted by goal N``) and replaces a queued one (``canceled`` at once, same reason): at
  most one goal runs and at most one waits;
- an invalid goal fails at once (:meth:`GoalManager.reject`) without preempting anything;
- :meth:`GoalManager.cancel` cancels the running and the queued goal with a reason;
- :meth:`GoalManager.deactivate` cancels both and makes every later goal fail with failure
  ``inactive`` until :meth:`GoalManager.activate` (a lifecycle node's inactive state);
- :meth:`GoalManager.shutdown` does the same for good and stops the worker thread.

The goals run one at a time in a worker thread (:meth:`GoalManager.start`) that calls
``run(goal)``; ``run`` ends the goal with :meth:`GoalManager.finish` and polls
``goal.cancel`` (a ``threading.Event``, usable as a :data:`~hacoll_ros.core.cancellation.Cancel`)
while it works. Statuses are handed to the ``report`` callback, called outside the manager's
lock, for one goal always in the order accepted -> final.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import logging
import threading
from typing import Any, Callable, TypeVar

LOG = logging.getLogger(__name__)

ACCEPTED, SUCCEEDED, FAILED, CANCELED = 'accepted', 'succeeded', 'failed', 'canceled'
FINAL_STATES = (SUCCEEDED, FAILED, CANCELED)


@dataclass(eq=False)
class Goal:
    """
    One request as the manager and the worker see it.

    ``stamp`` (sec, nanosec) and ``frame`` echo the request's header so that a caller can
    find its own status. Subclass it to carry the request's data (the planner's goal pose).
    """

    goal_id: int
    source: str                                 # where it came from (a topic, a service)
    stamp: tuple[int, int] = (0, 0)             # the request's header.stamp (sec, nanosec)
    frame: str = ''                             # the request's header.frame_id
    cancel: threading.Event = field(default_factory=threading.Event)
    done: threading.Event = field(default_factory=threading.Event)
    # the caller may be answered: set with ``done``, or before it by the worker (the planner's
    # monitored goal once its trajectory is sent, a plan not sent to the controller once made)
    answered: threading.Event = field(default_factory=threading.Event)
    cancel_reason: str = 'canceled'
    state: str = ''                             # '' until submitted or rejected
    reason: str = ''                            # the reason of the final status
    failure: str = ''                           # failure code of a failed goal

    @property
    def final(self) -> bool:
        """Tell whether the final status was reported (``done`` is set)."""
        return self.done.is_set()

    def request_cancel(self, reason: str) -> bool:
        """Ask a running goal to stop with ``reason``; False if it was already asked."""
        if self.cancel.is_set():
            return False
        self.cancel_reason = reason
        self.cancel.set()
        return True


G = TypeVar('G', bound=Goal)

#: ``report(goal, state, reason, **details)``; details are those given to finish().
Report = Callable[..., None]


class GoalManager:
    """
    Ids, queue, preemption, cancel and final statuses of goals run one at a time.

    Parameters
    ----------
    report
        Called as ``report(goal, state, reason, **details)`` for every status: ``accepted``
        on submit and one final state per goal (``details`` are the keyword arguments of
        :meth:`finish`, e.g. the planner's result; ``failure`` is always given for a final
        state). Called outside the lock, never twice with a final state for one goal; an
        exception it raises is logged and does not stop the bookkeeping.
    after
        Optional; called as ``after(goal, state, reason)`` for a final state once
        ``goal.done`` is set (the waiting service answers meanwhile): for what need not
        delay the answer, e.g. the log line (an rclpy log line is 0.6 ms: /rosout and the
        console). Its exceptions are logged too.
    active
        Accept goals from the start (False: every submitted goal fails ``inactive`` until
        :meth:`activate`).
    inactive_reason
        Reason of the goals refused while not active (until :meth:`deactivate` gives one).

    """

    def __init__(self, report: Report, active: bool = True,
                 inactive_reason: str = 'not active',
                 after: Callable[[Goal, str, str], None] | None = None) -> None:
        self._report = report
        self._after = after
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._next_id = 1
        self._current: Goal | None = None
        self._pending: Goal | None = None
        self._active = bool(active)
        self._inactive_reason = inactive_reason
        self._stopping = False
        self._worker: threading.Thread | None = None
        self._counts = {'received': 0, 'rejected': 0, 'inactive': 0, SUCCEEDED: 0, FAILED: 0,
                        CANCELED: 0}
        self._failed_by: dict[str, int] = {}

    # -- goals in --------------------------------------------------------------------------
    def new_goal(self, source: str, stamp: tuple[int, int] = (0, 0), frame: str = '',
                 goal_type: type[G] = Goal, **fields: Any) -> G:
        """Make a goal of ``goal_type`` with the next id (counted as ``received``)."""
        with self._lock:
            goal_id = self._next_id
            self._next_id += 1
            self._counts['received'] += 1
        return goal_type(goal_id, source, stamp=(int(stamp[0]), int(stamp[1])),
                         frame=str(frame), **fields)

    def reject(self, goal: Goal, reason: str, failure: str = 'invalid_input') -> bool:
        """Fail an unusable goal at once (counted ``rejected``); the running goal goes on."""
        with self._lock:
            if goal.state:
                return False
            self._counts['rejected'] += 1
        return self.finish(goal, FAILED, reason, failure=failure)

    def submit(self, goal: Goal) -> bool:
        """
        Accept ``goal`` and queue it, preempting the running and replacing a queued goal.

        Returns False when the manager is inactive or shut down: the goal then fails at once
        with failure ``inactive`` (after its ``accepted`` status, so every goal reads the
        same: accepted, then one final status) and nothing is preempted.
        """
        with self._lock:
            if goal.state:
                raise ValueError(f'goal {goal.goal_id} was already submitted')
            goal.state = ACCEPTED
            refused = None
            if self._stopping or not self._active:
                refused = self._inactive_reason
        self._call_report(goal, ACCEPTED, '')
        if refused is not None:
            with self._lock:
                self._counts['inactive'] += 1
            self.finish(goal, FAILED, refused, failure='inactive')
            return False
        with self._lock:
            if self._stopping or not self._active:   # deactivated meanwhile
                refused = self._inactive_reason
            else:
                for old in (self._current, self._pending):
                    if old is not None:
                        old.request_cancel(f'preempted by goal {goal.goal_id}')
                dropped, self._pending = self._pending, goal
                self._wake.notify_all()
        if refused is not None:
            with self._lock:
                self._counts['inactive'] += 1
            self.finish(goal, FAILED, refused, failure='inactive')
            return False
        if dropped is not None:
            self.finish(dropped, CANCELED, dropped.cancel_reason)
        return True

    # -- goals out -------------------------------------------------------------------------
    def finish(self, goal: Goal, state: str, reason: str, failure: str = '',
               **details: Any) -> bool:
        """
        Give ``goal`` its final ``state`` with ``reason``; only the first call counts.

        ``failure`` (a code) is kept for ``failed`` only. Returns False when the goal already
        had its final status. ``goal.done`` is set after ``report`` returned.
        """
        if state not in FINAL_STATES:
            raise ValueError(f'{state!r} is not a final state {FINAL_STATES}')
        with self._lock:
            if goal.state in FINAL_STATES:
                return False
            goal.state, goal.reason = state, reason
            goal.failure = failure if state == FAILED else ''
            self._counts[state] += 1
            if state == FAILED:
                code = goal.failure or 'unknown'
                self._failed_by[code] = self._failed_by.get(code, 0) + 1
        self._call_report(goal, state, reason, failure=goal.failure, **details)
        goal.done.set()
        goal.answered.set()
        if self._after is not None:
            try:
                self._after(goal, state, reason)
            except Exception as exc:  # noqa: BLE001 - as for report
                LOG.error('goal %d: after %s failed: %r', goal.goal_id, state, exc)
        return True

    def cancel(self, reason: str) -> list[int]:
        """
        Cancel the running and the queued goal with ``reason``; return their ids.

        The running goal ends ``canceled`` when ``run`` sees ``goal.cancel``, the queued one
        ends ``canceled`` at once.
        """
        with self._lock:
            running, queued = self._current, self._pending
            self._pending = None
            ids = []
            if running is not None and running.state not in FINAL_STATES:
                running.request_cancel(reason)
                ids.append(running.goal_id)
            if queued is not None:
                queued.request_cancel(reason)
                ids.append(queued.goal_id)
        if queued is not None:
            self.finish(queued, CANCELED, queued.cancel_reason)
        return ids

    # -- lifecycle -------------------------------------------------------------------------
    @property
    def active(self) -> bool:
        """Tell whether goals are accepted."""
        with self._lock:
            return self._active and not self._stopping

    def activate(self) -> None:
        """Accept goals again."""
        with self._lock:
            self._active = True

    def deactivate(self, reason: str, wait: float | None = 10.0,
                   refuse_reason: str | None = None) -> list[int]:
        """
        Stop accepting goals: later goals fail ``inactive`` with ``refuse_reason``.

        The running and queued goals are canceled with ``reason`` (also the default of
        ``refuse_reason``); waits up to ``wait`` s (None: forever) for the running goal's
        final status. Returns the canceled ids.
        """
        with self._lock:
            self._active = False
            if not self._stopping:
                self._inactive_reason = reason if refuse_reason is None else refuse_reason
        running = self.current
        ids = self.cancel(reason)
        if running is not None and wait != 0:
            running.done.wait(wait)
        return ids

    @property
    def current(self) -> Goal | None:
        """Return the running goal, if any."""
        with self._lock:
            return self._current

    @property
    def pending(self) -> Goal | None:
        """Return the queued goal, if any."""
        with self._lock:
            return self._pending

    def counts(self) -> dict[str, Any]:
        """
        Counters: received, rejected (invalid), inactive, succeeded, failed, canceled.

        ``failed_by`` maps each failure code to its failed goals (``unknown`` for a goal
        failed without a code); its values sum to ``failed``.
        """
        with self._lock:
            return {**self._counts, 'failed_by': dict(self._failed_by)}

    # -- worker ----------------------------------------------------------------------------
    def start(self, run: Callable[[Goal], None], name: str = 'goal_worker') -> None:
        """Run the queued goals one at a time in a daemon thread that calls ``run(goal)``."""
        with self._lock:
            if self._worker is not None:
                raise RuntimeError('the goal worker is already running')
            self._worker = threading.Thread(target=self._work, args=(run,), name=name,
                                            daemon=True)
        self._worker.start()

    def next_goal(self, timeout: float | None = None) -> Goal | None:
        """
        Wait for the queued goal and make it the running one (the worker's side).

        Returns None on shutdown or after ``timeout`` s without a goal.
        """
        with self._lock:
            if not self._wake.wait_for(lambda: self._pending is not None or self._stopping,
                                       timeout):
                return None
            if self._stopping:
                return None
            goal, self._pending = self._pending, None
            self._current = goal
            return goal

    def goal_ended(self, goal: Goal) -> None:
        """Mark the worker done with ``goal``; a goal left without a final status fails."""
        with self._lock:
            if self._current is goal:
                self._current = None
        self.finish(goal, FAILED, 'ended without a result', failure='internal')

    def _work(self, run: Callable[[Goal], None]) -> None:
        while True:
            goal = self.next_goal()
            if goal is None:
                return
            try:
                if goal.cancel.is_set():
                    self.finish(goal, CANCELED, goal.cancel_reason)
                else:
                    run(goal)
            except Exception as exc:  # noqa: BLE001 - a bug must fail the goal, not the worker
                LOG.error('goal %d: error in the worker: %r', goal.goal_id, exc, exc_info=True)
                self.finish(goal, FAILED, f'internal planner error: {exc!r}',
                            failure='internal')
            finally:
                self.goal_ended(goal)

    def shutdown(self, reason: str = 'shutting down', timeout: float = 10.0) -> bool:
        """
        Cancel every goal with ``reason``, refuse new ones, stop the worker (idempotent).

        Waits up to ``timeout`` s for the worker; the running goal's final status has been
        reported when this returns True. A goal still running after the timeout (a ``run``
        that ignores ``goal.cancel``) is left to finish on its own; returns False then.
        """
        with self._lock:
            self._stopping = True
            self._inactive_reason = reason
            self._wake.notify_all()
        self.cancel(reason)
        worker = self._worker
        if worker is not None and worker is not threading.current_thread():
            worker.join(timeout)
            return not worker.is_alive()
        return True

    def _call_report(self, goal: Goal, state: str, reason: str, **details: Any) -> None:
        try:
            self._report(goal, state, reason, **details)
        except Exception as exc:  # noqa: BLE001 - a failing sink must not break the bookkeeping
            LOG.error('goal %d: reporting %s failed: %r', goal.goal_id, state, exc)
