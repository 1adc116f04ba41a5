"""
Node health on ``/diagnostics``: one ``diagnostic_msgs/DiagnosticStatus`` per node, about 1 Hz.

Every node of the suite publishes a ``diagnostic_msgs/DiagnosticArray`` on the absolute topic
``/diagnostics`` (the ROS convention; ``diagnostic_aggregator`` and ``rqt_robot_monitor`` listen
there, so it stays absolute in a namespaced pipeline; the node's namespace is in the status
name) every ``diagnostics_period`` s (default 1.0). The array holds one status:

- ``name``: ``'<fully qualified node name>: <what>'``, e.g. ``'/cell_a/occupancy_mapper:
  occupancy map'``;
- ``hardware_id``: ``''`` (the nodes are software);
- ``level``: OK, WARN or ERROR, ``message``: why (every finding, worst first, ``'; '``-joined);
- ``values``: the node's counters (what ``~/stats`` / ``~/status`` hold, plus a few health
  inputs such as matched publishers) flattened to ``KeyValue`` strings, nested keys joined with
  ``.`` (``rejected.wrong_frame``), lists as JSON.

The level comes from pure rules over the counters of this report and of the previous one
(:func:`diagnose`): a rule sees both snapshots, so "messages lost since the last report" is a
rule, and a node returns to OK in the report after the loss stopped. Counters missing from a
snapshot count as 0, so the first report compares against a node that has counted nothing.
The rule tables of the nodes are at the end of this module (``*_RULES``), so that they are
tested without ROS (``test/ros/test_diagnostic_rules.py``) and documented in one place.

:class:`NodeDiagnostics` is the ROS side: it declares ``diagnostics_period`` (and, for nodes
with an input stream, ``diagnostics_stale_after``) on the node's parameter table, makes the
publisher and the timer, keeps the previous snapshot and publishes.
"""

from __future__ import annotations

import json
import math
import time
from typing import Any, Callable, Iterable, Mapping, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from hacoll_ros.core.human.occupancy import OFF_GRID_WARN_SHARE
from hacoll_ros.ros.params import ParameterTable, ParamSpec, positive
from hacoll_ros.ros.qos import DIAGNOSTICS_QOS

__all__ = ['OK', 'WARN', 'ERROR', 'LEVEL_NAMES', 'DIAGNOSTICS_TOPIC', 'Finding', 'Rule',
           'lookup', 'total', 'delta', 'increased', 'fraction_above', 'condition', 'stale_input',
           'evaluate', 'flatten', 'diagnose', 'NodeDiagnostics']

OK, WARN, ERROR = 0, 1, 2
LEVEL_NAMES = {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR'}
#: Absolute by ROS convention (the aggregator's input), also in a namespaced pipeline.
DIAGNOSTICS_TOPIC = '/diagnostics'

Finding = tuple  # (level, message)
Rule = Callable[[Mapping[str, Any], Mapping[str, Any]], 'Finding | None']


# -- counters --------------------------------------------------------------------------------
def lookup(counters: Mapping[str, Any], path: str, default: Any = None) -> Any:
    """Value at a dotted ``path`` (``'goals.failed_by.no_cost_map'``), ``default`` if absent."""
    value: Any = counters
    for key in path.split('.'):
        if not isinstance(value, Mapping) or key not in value:
            return default
        value = value[key]
    return value


def total(counters: Mapping[str, Any], path: str) -> float:
    """Return the number at ``path`` (a mapping is summed, e.g. by reason; absent = 0)."""
    def _sum(v: Any) -> float:
        if isinstance(v, Mapping):
            return sum(_sum(x) for x in v.values())
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return 0
        return v
    return _sum(lookup(counters, path, 0))


def delta(current: Mapping[str, Any], previous: Mapping[str, Any], path: str) -> float:
    """Increase of the counter at ``path`` since the previous snapshot (absent there = 0)."""
    return total(current, path) - total(previous, path)


def _by_reason(current: Mapping[str, Any], previous: Mapping[str, Any], path: str) -> str:
    """``'reason n, ...'`` of the per-reason counters at ``path`` that increased."""
    now = lookup(current, path, {})
    if not isinstance(now, Mapping):
        return ''
    grown = {k: total(now, k) - total(lookup(previous, path, {}) or {}, k) for k in now}
    return ', '.join(f'{k} {_num(v)}' for k, v in sorted(grown.items()) if v > 0)


def _num(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else f'{value:.3g}'


# -- rules -----------------------------------------------------------------------------------
def increased(path: str, level: int, what: str) -> Rule:
    """
    Rule: a finding at ``level`` when the counter at ``path`` grew since the last report.

    The message is ``'<n> <what> since the last report (<path> <total>)'``; for a per-reason
    mapping the reasons that grew are named.
    """
    def rule(current: Mapping[str, Any], previous: Mapping[str, Any]) -> Finding | None:
        d = delta(current, previous, path)
        if d <= 0:
            return None
        reasons = _by_reason(current, previous, path)
        detail = f': {reasons}' if reasons else ''
        return level, (f'{_num(d)} {what} since the last report{detail} ({path} '
                       f'{_num(total(current, path))})')
    return rule


def fraction_above(part: str, whole: str | Sequence[str], fraction: float, level: int,
                   what: str, min_whole: int = 1) -> Rule:
    """
    Rule: a finding when more than ``fraction`` of what arrived since the last report was refused.

    ``part`` is the refused counter (a per-reason mapping is summed and its reasons named),
    ``whole`` the counter (or counters, summed) of everything that arrived; nothing is found
    while fewer than ``min_whole`` arrived.
    """
    wholes = (whole,) if isinstance(whole, str) else tuple(whole)

    def rule(current: Mapping[str, Any], previous: Mapping[str, Any]) -> Finding | None:
        d_part = delta(current, previous, part)
        d_whole = sum(delta(current, previous, w) for w in wholes)
        if d_whole < max(1, min_whole) or d_part <= 0 or d_part / d_whole <= fraction:
            return None
        reasons = _by_reason(current, previous, part)
        detail = f' ({reasons})' if reasons else ''
        return level, (f'{_num(d_part)} of {_num(d_whole)} {what} since the last report'
                       f'{detail}: more than {fraction:.0%}')
    return rule


def condition(predicate: Callable[[Mapping[str, Any], Mapping[str, Any]], bool], level: int,
              message: str | Callable[[Mapping[str, Any]], str]) -> Rule:
    """Rule: a finding when ``predicate(current, previous)`` holds (message: text or callable)."""
    def rule(current: Mapping[str, Any], previous: Mapping[str, Any]) -> Finding | None:
        if not predicate(current, previous):
            return None
        return level, message(current) if callable(message) else message
    return rule


def stale_input(what: str, level: int = WARN) -> Rule:
    """
    Rule: a finding when no input arrived for ``stale_after_s`` while publishers are matched.

    Reads ``input_idle_s`` (seconds since the input counter last grew, or since start),
    ``input_publishers`` and ``stale_after_s``, which :class:`NodeDiagnostics` adds.
    """
    def rule(current: Mapping[str, Any], previous: Mapping[str, Any]) -> Finding | None:
        idle = lookup(current, 'input_idle_s')
        pubs = total(current, 'input_publishers')
        limit = lookup(current, 'stale_after_s')
        if idle is None or limit is None or pubs <= 0 or idle <= limit:
            return None
        return level, (f'no {what} for {idle:.1f} s while {_num(pubs)} publisher(s) are '
                       f'matched (diagnostics_stale_after {limit:g} s): the output is stale')
    return rule


def evaluate(current: Mapping[str, Any], previous: Mapping[str, Any] | None,
             rules: Iterable[Rule], ok_message: str = 'ok') -> tuple[int, str]:
    """
    Level and message of one report: the worst finding, every finding named, worst first.

    A rule that raises is itself an ERROR finding (a health check must not hide a bug).
    """
    previous = previous or {}
    findings = []
    for rule in rules:
        try:
            found = rule(current, previous)
        except Exception as exc:  # noqa: BLE001 - report it, never crash the node
            found = ERROR, f'health rule failed: {exc!r}'
        if found is not None:
            findings.append(found)
    if not findings:
        return OK, ok_message
    findings.sort(key=lambda f: -f[0])
    return findings[0][0], '; '.join(m for _level, m in findings)


def flatten(counters: Mapping[str, Any], prefix: str = '') -> list[tuple[str, str]]:
    """Counters as ``(key, text)`` pairs: nested keys joined by ``.``, lists as JSON."""
    out: list[tuple[str, str]] = []
    for key in sorted(counters, key=str):
        value = counters[key]
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            if value:
                out.extend(flatten(value, name + '.'))
            else:
                out.append((name, '{}'))
        elif isinstance(value, bool):
            out.append((name, 'true' if value else 'false'))
        elif value is None:
            out.append((name, ''))
        elif isinstance(value, float):
            out.append((name, repr(value) if math.isfinite(value) else str(value)))
        elif isinstance(value, (int, str)):
            out.append((name, str(value)))
        else:
            out.append((name, json.dumps(value, default=str)))
    return out


def diagnose(current: Mapping[str, Any], previous: Mapping[str, Any] | None,
             rules: Iterable[Rule], ok_message: str = 'ok'
             ) -> tuple[int, str, list[tuple[str, str]]]:
    """``(level, message, key_values)`` of one report (see :func:`evaluate`, :func:`flatten`)."""
    level, message = evaluate(current, previous, rules, ok_message)
    return level, message, flatten(current)


# -- ROS side ----------------------------------------------------------------------------------
PERIOD_PARAM = ParamSpec('diagnostics_period', 1.0, 'period of the node status on '
                         '/diagnostics (diagnostic_msgs/DiagnosticArray), s', check=positive,
                         constraints='> 0', read_only=True)
STALE_PARAM = ParamSpec('diagnostics_stale_after', 5.0, '/diagnostics turns WARN when no input '
                        'arrived for this long while a publisher is matched, s', check=positive,
                        constraints='> 0')


class NodeDiagnostics:
    """
    Publish one node's status on ``/diagnostics`` every ``diagnostics_period`` s.

    Parameters
    ----------
    node
        The node (its fully qualified name starts the status name).
    params
        The node's parameter table: ``diagnostics_period`` (and ``diagnostics_stale_after``
        when ``input_counter`` is given) are declared on it.
    what
        What the node does, the rest of the status name (``'occupancy map'``).
    counters
        Returns the counters of this report (a fresh mapping each call).
    rules
        The node's rules (see :func:`evaluate`).
    ok_message
        Message when no rule finds anything; a callable gets the counters.
    input_counter
        Dotted path of the counter of received input messages; when given, the report
        carries ``input_idle_s`` (seconds since it last grew, or since start) and
        ``stale_after_s`` for :func:`stale_input`.
    callback_group
        Callback group of the timer (a multi-threaded node's).

    """

    def __init__(self, node: Any, params: ParameterTable, what: str,
                 counters: Callable[[], Mapping[str, Any]], rules: Sequence[Rule],
                 ok_message: str | Callable[[Mapping[str, Any]], str] = 'ok',
                 input_counter: str | None = None, callback_group: Any = None) -> None:
        params.declare([PERIOD_PARAM] + ([STALE_PARAM] if input_counter else []))
        self._params = params
        self.name = f'{node.get_fully_qualified_name()}: {what}'
        self._node = node
        self._counters = counters
        self._rules = tuple(rules)
        self._ok_message = ok_message
        self._input_counter = input_counter
        self._input_seen: float | None = None
        self._input_since = time.monotonic()
        self._previous: Mapping[str, Any] | None = None
        self.last: tuple[int, str] | None = None
        self._pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        self._timer = node.create_timer(float(params['diagnostics_period']), self.publish,
                                        callback_group=callback_group)

    @property
    def publisher(self) -> Any:
        """Return the publisher of ``/diagnostics`` (to wait for acknowledgements at exit)."""
        return self._pub

    def snapshot(self) -> dict[str, Any]:
        """Counters of this report, with the input-staleness entries when configured."""
        current = dict(self._counters())
        if self._input_counter:
            now = time.monotonic()
            seen = total(current, self._input_counter)
            if self._input_seen is None or seen != self._input_seen:
                if self._input_seen is not None or seen:
                    self._input_since = now
                self._input_seen = seen
            current['input_idle_s'] = round(now - self._input_since, 3)
            current['stale_after_s'] = float(self._params['diagnostics_stale_after'])
        return current

    def status(self) -> DiagnosticStatus:
        """Evaluate the rules on a new snapshot (it becomes the previous one) and return it."""
        current = self.snapshot()
        ok = self._ok_message(current) if callable(self._ok_message) else self._ok_message
        level, message, values = diagnose(current, self._previous, self._rules, ok)
        self._previous = current
        self.last = (level, message)
        return DiagnosticStatus(level=bytes([level]), name=self.name, message=message,
                                hardware_id='',
                                values=[KeyValue(key=k, value=v) for k, v in values])

    def publish(self) -> None:
        """Publish one DiagnosticArray with the node's status (never raises)."""
        try:
            status = self.status()
            msg = DiagnosticArray(status=[status])
            msg.header.stamp = self._node.get_clock().now().to_msg()
            self._pub.publish(msg)
        except Exception as exc:  # noqa: BLE001 - health reporting must not stop the node
            try:
                self._node.get_logger().debug(f'/diagnostics not published: {exc}')
            except Exception:  # noqa: BLE001 - the context is gone
                pass


# -- the nodes' rules ------------------------------------------------------------------------
#: A share of refused input above which a node warns (bodies, clouds, messages per report).
REJECTED_WARN_FRACTION = 0.5

LOSS_RULES = (
    increased('lost', WARN, 'message(s) lost on the input (publication sequence gaps)'),
    increased('lost_before_first', WARN, 'message(s) published before the first one received '
              '(sent before this node subscribed, or lost)'),
    increased('loss_untracked', WARN, 'message(s) received while several publishers were '
              'matched: losses not tracked'),
)

SKELETON_INGEST_RULES = (
    condition(lambda c, p: total(c, 'inputs') <= 0, ERROR,
              'no input: marker_topic and pose_topic are both empty'),
) + LOSS_RULES + (
    increased('malformed', WARN, 'malformed message(s) dropped'),
    fraction_above('rejected', ('accepted', 'total_rejected'), REJECTED_WARN_FRACTION, WARN,
                   'bodies rejected'),
    stale_input('tracker message'),
)


def _off_grid(c: Mapping[str, Any], p: Mapping[str, Any]) -> bool:
    """Most skeleton joints added since the last report lie outside the grid."""
    out = delta(c, p, 'joints.outside')
    whole = out + delta(c, p, 'joints.inside')
    return whole > 0 and out / whole > OFF_GRID_WARN_SHARE


def _off_grid_text(c: Mapping[str, Any]) -> str:
    j = c.get('joints') or {}
    return (f'most skeleton joints are outside the grid ({float(j.get("outside_share", 0)):.0%}'
            f' of all, more than {OFF_GRID_WARN_SHARE:.0%} since the last report): joints '
            f'span {j.get("extent")} m, the grid {j.get("grid")} m; check the camera extrinsic')


OCCUPANCY_MAPPER_RULES = LOSS_RULES + (
    fraction_above('rejected', 'messages', REJECTED_WARN_FRACTION, WARN,
                   'skeleton messages rejected'),
    condition(_off_grid, WARN, _off_grid_text),
    increased('saturated_increments', WARN, 'voxel increment(s) not made (count at 2^63 - 1)'),
    stale_input('skeleton message'),
)


def _silent_text(c: Mapping[str, Any]) -> str:
    since = lookup(c, 'skeletons.since_frame_s')
    ago = f' for {since:.1f} s' if isinstance(since, (int, float)) else ''
    return f'the skeleton tracker is silent: no human/skeleton frame{ago}'


def _tracking(state: str, key: str | None = None) -> Callable[..., bool]:
    """Predicate: ``skeletons.tracking`` is ``state`` (and the flag at ``key`` is true)."""
    return lambda c, p: (lookup(c, 'skeletons.tracking') == state
                         and (key is None or bool(lookup(c, key))))


COSTMAP_PUBLISHER_RULES = (
    increased('rejected', WARN, 'occupancy cloud(s) rejected, the last good map is kept'),
    increased('skeletons.rejected_by', WARN, 'skeleton frame(s) refused, the live bodies kept'),
    condition(_tracking('silent', 'live_layer'), WARN,
              lambda c: _silent_text(c) + ' (live_human keeps drawing the last bodies: the '
              'person may still be there)'),
    condition(_tracking('never', 'live_layer'), WARN, 'live_human layer listed, no skeleton '
              'frame received yet (is a person sensor publishing human/skeleton?)'),
)


def _no_costmap(c: Mapping[str, Any]) -> bool:
    return lookup(c, 'mode') != 'rrt' and total(c, 'costmaps.accepted') <= 0


def _no_costmap_text(c: Mapping[str, Any]) -> str:
    refused = total(c, 'costmaps.rejected')
    last = lookup(c, 'costmaps.last_reason') or ''
    more = f' ({_num(refused)} refused, the last: {last})' if refused else ''
    return f'no cost map yet on {lookup(c, "costmap_topic", "the cost map topic")}{more}'


STOMP_PLANNER_RULES = (
    condition(lambda c, p: _no_costmap(c) and delta(c, p, 'goals.failed_by.no_cost_map') > 0,
              ERROR, lambda c: 'goals fail: ' + _no_costmap_text(c)),
    condition(lambda c, p: _no_costmap(c), WARN, _no_costmap_text),
    condition(lambda c, p: lookup(c, 'robot') is None
              and delta(c, p, 'goals.failed_by.no_robot_model') > 0, ERROR,
              'goals fail: no robot model yet (robot_description not received)'),
    condition(lambda c, p: lookup(c, 'robot') is None, WARN,
              'no robot model yet (robot_description not received)'),
    increased('costmaps.rejected', WARN, 'cost map(s) refused, the last good map is kept'),
    increased('joint_states.rejected', WARN, 'joint state message(s) rejected'),
    increased('goals.failed_by.no_joint_state', WARN, 'goal(s) failed for want of a current '
              'joint state'),
    increased('goals.failed_by.no_history', WARN, 'goal(s) failed: the cost map holds no '
              'history of the person yet (min_history)'),
    increased('goals.failed_by.internal', WARN, 'goal(s) failed with an internal planner error'),
    # execution monitoring: the arm had to stop for a person, or the cell did not execute
    increased('monitor.stops', WARN, 'stop(s) sent to the arm for a predicted intrusion of a '
              'live body'),
    increased('monitor.not_followed', WARN, 'monitored goal(s) failed: the arm did not follow '
              'the trajectory sent (not_followed; is the controller refusing it?)'),
    increased('monitor.execution_timeouts', WARN, 'monitored goal(s) failed: the arm did not '
              'reach the goal in time (execution_timeout; is the controller running?)'),
    increased('skeletons.rejected_by', WARN, 'skeleton frame(s) refused, the live bodies kept'),
    # the person was not protected, or a stop could not be made: an error, not a warning
    increased('monitor.separation_violations', ERROR, 'monitored goal(s) failed: the moving arm '
              'came within separation_distance of a live body (separation_violated)'),
    increased('monitor.emergency_holds', ERROR, 'stop(s) that no brake within the joint limits '
              'fitted: the arm was held at once (abrupt)'),
    increased('goals.failed_by.not_stopped', ERROR, 'goal(s) failed: the moving arm could not '
              'be stopped for them (not_stopped)'),
    increased('monitor.preemption_waits', WARN, 'preempting goal(s) waited for the arm to come '
              'to rest: their plan could not continue the running stop'),
    # a silent tracker is unknown, not empty (execute and monitor on: 'monitoring')
    condition(_tracking('silent', 'monitoring'), WARN,
              lambda c: _silent_text(c) + ': whether a person is there is unknown'),
    condition(_tracking('never', 'monitoring'), WARN, 'monitor on, no skeleton frame received '
              'yet (is a person sensor publishing human/skeleton?)'),
    increased('goals.failed_by.tracking_lost', WARN, 'monitored goal(s) failed: the skeleton '
              'tracker was silent (tracking_lost)'),
)

SESSION_RECORDER_RULES = (
    increased('write_errors', ERROR, 'message(s) could not be written to the bag'),
    condition(lambda c, p: total(c, 'write_errors') > 0 and delta(c, p, 'write_errors') <= 0,
              WARN, lambda c: f'{_num(total(c, "write_errors"))} message(s) could not be '
              f'written earlier; the bag misses them (last error: '
              f'{lookup(c, "last_write_error", "")})'),
    condition(lambda c, p: bool(lookup(c, 'reindex_failed')), WARN,
              lambda c: 'unfinished session(s) could not be repaired at start: '
              + ', '.join(sorted(lookup(c, 'reindex_failed')))),
    condition(lambda c, p: bool(lookup(c, 'skipped')), WARN,
              lambda c: 'topics not recorded: ' + '; '.join(
                  f'{t}: {r}' for t, r in sorted(lookup(c, 'skipped').items()))),
)


def _unacked(c: Mapping[str, Any], with_subscribers: bool) -> list[str]:
    """Unacknowledged topics of the player that had (or had no) subscriber at the end."""
    topics = lookup(c, 'topics', {}) or {}
    return [t for t in lookup(c, 'unacked_topics', []) or []
            if bool((topics.get(t) or {}).get('subscribers')) == with_subscribers]


BAG_PLAYER_RULES = (
    condition(lambda c, p: lookup(c, 'state') == 'done' and total(c, 'published') <= 0, ERROR,
              'playback ended without publishing a message'),
    condition(lambda c, p: total(c, 'read_problems') > 0, WARN,
              lambda c: f'the bag is partly unreadable: {_num(total(c, "read_problems"))} '
              'problem(s) (see ~/status read)'),
    condition(lambda c, p: bool(lookup(c, 'skipped')), WARN,
              lambda c: 'topics not played: ' + ', '.join(sorted(lookup(c, 'skipped')))),
    condition(lambda c, p: bool(_unacked(c, True)), WARN,
              lambda c: 'not every reliable subscriber acknowledged everything (DDS gives no '
              'count): ' + ', '.join(_unacked(c, True))),
    condition(lambda c, p: bool(_unacked(c, False)), WARN,
              lambda c: 'no subscriber matched at the end, nothing acknowledged: '
              + ', '.join(_unacked(c, False))),
)
