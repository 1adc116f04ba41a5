"""GoalManager: ids, preemption, cancel, one final status per goal, shutdown, a real worker."""

from __future__ import annotations

import threading

import pytest

from hacoll_ros.core.execution.goal_manager import (ACCEPTED, CANCELED, FAILED, FINAL_STATES,
                                                    Goal, GoalManager, SUCCEEDED)


class Recorder:
    """The ``report`` sink: every status in order, thread-safe."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.statuses: list[tuple[int, str, str, dict]] = []

    def __call__(self, goal: Goal, state: str, reason: str, **details) -> None:
        with self.lock:
            self.statuses.append((goal.goal_id, state, reason, details))

    def of(self, goal_id: int) -> list[tuple[str, str]]:
        with self.lock:
            return [(s, r) for g, s, r, _ in self.statuses if g == goal_id]

    def finals(self, goal_id: int) -> list[tuple[str, str]]:
        return [(s, r) for s, r in self.of(goal_id) if s in FINAL_STATES]


class Blocking:
    """A ``run`` that holds each goal until released or canceled (like a planner)."""

    def __init__(self, manager: GoalManager) -> None:
        self.manager = manager
        self.started = threading.Event()
        self.release = threading.Event()
        self.running: list[int] = []

    def __call__(self, goal: Goal) -> None:
        self.running.append(goal.goal_id)
        self.started.set()
        while not goal.cancel.wait(0.005):
            if self.release.is_set():
                self.manager.finish(goal, SUCCEEDED, '', plan='ok')
                return
        self.manager.finish(goal, CANCELED, goal.cancel_reason)


@pytest.fixture
def managed():
    rec = Recorder()
    manager = GoalManager(rec)
    run = Blocking(manager)
    manager.start(run)
    yield manager, rec, run
    manager.shutdown('test over')


def test_ids_and_header_echo():
    manager = GoalManager(Recorder())
    a = manager.new_goal('plan', (12, 34), 'world')
    b = manager.new_goal('goal_pose')
    assert (a.goal_id, b.goal_id) == (1, 2)
    assert a.stamp == (12, 34) and a.frame == 'world' and a.source == 'plan'
    assert manager.counts()['received'] == 2


def test_goal_subclass_carries_request_data():
    class Mine(Goal):
        pass

    manager = GoalManager(Recorder())
    goal = manager.new_goal('x', goal_type=Mine)
    assert isinstance(goal, Mine) and goal.goal_id == 1


def test_a_goal_runs_and_succeeds_with_accepted_first(managed):
    manager, rec, run = managed
    goal = manager.new_goal('plan', (1, 2), 'world')
    assert manager.submit(goal)
    assert run.started.wait(10)
    assert manager.current is goal
    run.release.set()
    assert goal.done.wait(10)
    assert rec.of(goal.goal_id) == [(ACCEPTED, ''), (SUCCEEDED, '')]
    details = [d for g, s, _, d in rec.statuses if s == SUCCEEDED][0]
    assert details['plan'] == 'ok' and details['failure'] == ''
    assert goal.state == SUCCEEDED and manager.counts()[SUCCEEDED] == 1


def test_newer_goal_preempts_the_running_one(managed):
    manager, rec, run = managed
    first = manager.new_goal('goal_pose')
    manager.submit(first)
    assert run.started.wait(10)
    second = manager.new_goal('goal_pose')
    manager.submit(second)
    assert first.done.wait(10)
    assert rec.finals(first.goal_id) == [(CANCELED, f'preempted by goal {second.goal_id}')]
    run.release.set()
    assert second.done.wait(10)
    assert rec.finals(second.goal_id) == [(SUCCEEDED, '')]


def test_queued_goal_is_replaced_and_canceled_at_once():
    rec = Recorder()
    manager = GoalManager(rec)          # no worker: goals stay queued
    a, b = manager.new_goal('t'), manager.new_goal('t')
    manager.submit(a)
    assert manager.pending is a and not a.done.is_set() and not a.answered.is_set()
    manager.submit(b)
    # every final status answers the goal's caller too (~/plan waits on ``answered``)
    assert a.done.is_set() and a.answered.is_set() and manager.pending is b
    assert rec.of(a.goal_id) == [(ACCEPTED, ''), (CANCELED, f'preempted by goal {b.goal_id}')]


def test_cancel_running_and_queued_goals():
    rec = Recorder()
    manager = GoalManager(rec)
    release = threading.Event()
    started = threading.Event()

    def slow_to_stop(goal):             # a run that notices cancel only when released
        started.set()
        release.wait(10)
        manager.finish(goal, CANCELED, goal.cancel_reason)

    manager.start(slow_to_stop)
    a = manager.new_goal('t')
    manager.submit(a)
    assert started.wait(10)
    assert manager.cancel('canceled through ~/cancel') == [a.goal_id]
    b = manager.new_goal('t')
    manager.submit(b)                   # queued behind a, which has not stopped yet
    assert manager.pending is b and manager.current is a
    c = manager.new_goal('t')
    manager.submit(c)                   # replaces b in the queue: b canceled at once
    assert b.done.is_set()
    assert rec.finals(b.goal_id) == [(CANCELED, f'preempted by goal {c.goal_id}')]
    assert sorted(manager.cancel('canceled through ~/cancel')) == [a.goal_id, c.goal_id]
    assert c.done.is_set(), 'a queued goal is canceled at once'
    assert rec.finals(c.goal_id) == [(CANCELED, 'canceled through ~/cancel')]
    release.set()
    assert a.done.wait(10)
    assert rec.finals(a.goal_id) == [(CANCELED, 'canceled through ~/cancel')]
    assert manager.cancel('again') == []
    assert manager.shutdown()


def test_reject_does_not_preempt(managed):
    manager, rec, run = managed
    a = manager.new_goal('t')
    manager.submit(a)
    assert run.started.wait(10)
    bad = manager.new_goal('t')
    assert manager.reject(bad, 'unknown joint names')
    assert rec.finals(bad.goal_id) == [(FAILED, 'unknown joint names')]
    assert [d['failure'] for g, s, _, d in rec.statuses if g == bad.goal_id] == ['invalid_input']
    assert not a.cancel.is_set() and manager.current is a
    assert manager.counts()['rejected'] == 1
    with pytest.raises(ValueError):
        manager.submit(bad)


def test_finish_counts_only_once():
    rec = Recorder()
    manager = GoalManager(rec)
    goal = manager.new_goal('t')
    manager.submit(goal)
    assert manager.finish(goal, FAILED, 'first', failure='timeout')
    assert not manager.finish(goal, SUCCEEDED, 'second')
    assert not manager.finish(goal, CANCELED, 'third')
    assert rec.finals(goal.goal_id) == [(FAILED, 'first')]
    assert goal.failure == 'timeout' and goal.reason == 'first'
    assert manager.counts()[FAILED] == 1 and manager.counts()[SUCCEEDED] == 0
    with pytest.raises(ValueError):
        manager.finish(goal, ACCEPTED, '')


def test_worker_exception_fails_the_goal_and_the_worker_goes_on():
    rec = Recorder()
    manager = GoalManager(rec)
    calls = []

    def run(goal):
        calls.append(goal.goal_id)
        if len(calls) == 1:
            raise RuntimeError('boom')
        manager.finish(goal, SUCCEEDED, '')

    manager.start(run)
    a = manager.new_goal('t')
    manager.submit(a)
    assert a.done.wait(10)
    assert rec.finals(a.goal_id)[0][0] == FAILED and 'boom' in rec.finals(a.goal_id)[0][1]
    b = manager.new_goal('t')
    manager.submit(b)
    assert b.done.wait(10) and b.state == SUCCEEDED
    manager.shutdown()


def test_run_that_forgets_to_finish_fails_the_goal():
    rec = Recorder()
    manager = GoalManager(rec)
    manager.start(lambda goal: None)
    goal = manager.new_goal('t')
    manager.submit(goal)
    assert goal.done.wait(10)
    assert rec.finals(goal.goal_id) == [(FAILED, 'ended without a result')]
    manager.shutdown()


def test_a_failing_report_sink_does_not_break_the_bookkeeping():
    def report(goal, state, reason, **details):
        raise RuntimeError('publisher gone')

    manager = GoalManager(report)
    goal = manager.new_goal('t')
    manager.submit(goal)
    assert manager.finish(goal, SUCCEEDED, '') and goal.done.is_set()


def test_after_runs_once_per_final_state_once_done_is_set():
    rec = Recorder()
    seen = []

    def after(goal, state, reason):
        seen.append((goal.goal_id, state, reason, goal.done.is_set(),
                     rec.finals(goal.goal_id)))
        if state == FAILED:
            raise RuntimeError('logger gone')          # logged, the bookkeeping goes on

    manager = GoalManager(rec, after=after)
    a, b = manager.new_goal('t'), manager.new_goal('t')
    manager.submit(a)
    assert manager.finish(a, SUCCEEDED, 'ok') and not manager.finish(a, FAILED, 'again')
    manager.submit(b)
    assert manager.finish(b, FAILED, 'no', failure='timeout') and b.done.is_set()
    # after the report and the done event, one call per goal, not for accepted
    assert seen == [(a.goal_id, SUCCEEDED, 'ok', True, [(SUCCEEDED, 'ok')]),
                    (b.goal_id, FAILED, 'no', True, [(FAILED, 'no')])]
    assert manager.counts()[FAILED] == 1


def test_burst_of_50_goals_each_gets_exactly_one_final_status(managed):
    manager, rec, run = managed
    goals = []
    for _ in range(50):
        goal = manager.new_goal('goal_joints')
        manager.submit(goal)
        goals.append(goal)
    run.release.set()
    for goal in goals:
        assert goal.done.wait(10), goal.goal_id
    for goal in goals:
        states = [s for s, _ in rec.of(goal.goal_id)]
        assert states[0] == ACCEPTED and len(states) == 2, (goal.goal_id, states)
    assert goals[-1].state == SUCCEEDED
    for goal in goals[:-1]:          # each was preempted, or (a race) finished first
        assert goal.state in (CANCELED, SUCCEEDED)
        if goal.state == CANCELED:
            assert goal.reason.startswith('preempted by goal '), goal.reason
    counts = manager.counts()
    assert counts['received'] == 50
    assert counts[SUCCEEDED] + counts[CANCELED] + counts[FAILED] == 50


def test_concurrent_submitters_and_cancels_with_a_worker():
    """Four threads submit, one cancels, while the worker runs: still one final each."""
    rec = Recorder()
    manager = GoalManager(rec)

    def run(goal):
        if goal.cancel.wait(0.002):
            manager.finish(goal, CANCELED, goal.cancel_reason)
        else:
            manager.finish(goal, SUCCEEDED, '')

    manager.start(run)
    goals: list[Goal] = []
    lock = threading.Lock()
    stop = threading.Event()

    def submitter():
        for _ in range(40):
            goal = manager.new_goal('t')
            with lock:
                goals.append(goal)
            manager.submit(goal)

    def canceler():
        while not stop.is_set():
            manager.cancel('canceled through ~/cancel')
            stop.wait(0.001)

    threads = [threading.Thread(target=submitter) for _ in range(4)]
    cancel_thread = threading.Thread(target=canceler)
    cancel_thread.start()
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    stop.set()
    cancel_thread.join(10)
    for goal in goals:
        assert goal.done.wait(10), goal.goal_id
    assert len({g.goal_id for g in goals}) == 160
    for goal in goals:
        states = [s for s, _ in rec.of(goal.goal_id)]
        assert states[0] == ACCEPTED and len(states) == 2 and states[1] in FINAL_STATES, states
    manager.shutdown()


def test_shutdown_cancels_all_and_refuses_new_goals():
    rec = Recorder()
    manager = GoalManager(rec)
    run = Blocking(manager)
    manager.start(run)
    a = manager.new_goal('t')
    manager.submit(a)
    assert run.started.wait(10)
    assert manager.shutdown('node shutting down (SIGTERM)')
    assert a.done.is_set(), 'the running goal has its final status when shutdown returns'
    assert rec.finals(a.goal_id) == [(CANCELED, 'node shutting down (SIGTERM)')]
    late = manager.new_goal('t')
    assert not manager.submit(late)
    assert rec.of(late.goal_id) == [(ACCEPTED, ''), (FAILED, 'node shutting down (SIGTERM)')]
    assert late.failure == 'inactive'
    assert manager.shutdown('again')        # idempotent


def test_shutdown_cancels_a_queued_goal_too():
    rec = Recorder()
    manager = GoalManager(rec)
    a = manager.new_goal('t')
    manager.submit(a)
    manager.shutdown('node shutting down (SIGINT)')
    assert rec.finals(a.goal_id) == [(CANCELED, 'node shutting down (SIGINT)')]


def test_failed_goals_are_counted_by_failure_code():
    """``failed_by`` (the planner's goals.failed_by on /diagnostics) sums to ``failed``."""
    manager = GoalManager(Recorder())
    codes = ['no_cost_map', 'no_cost_map', 'timeout', '']
    for code in codes:
        goal = manager.new_goal('t')
        manager.submit(goal)
        assert manager.finish(goal, FAILED, 'why', failure=code)
    ok = manager.new_goal('t')
    manager.submit(ok)
    manager.finish(ok, SUCCEEDED, '')
    manager.reject(manager.new_goal('t'), 'bad input')
    manager.deactivate('off', wait=0)
    manager.submit(manager.new_goal('t'))                  # refused: failure inactive
    counts = manager.counts()
    assert counts['failed_by'] == {'no_cost_map': 2, 'timeout': 1, 'unknown': 1,
                                   'invalid_input': 1, 'inactive': 1}
    assert sum(counts['failed_by'].values()) == counts[FAILED] == 6
    counts['failed_by']['timeout'] = 99                    # a copy, not the manager's table
    assert manager.counts()['failed_by']['timeout'] == 1


def test_deactivate_cancels_and_refuses_until_activated(managed):
    manager, rec, run = managed
    a = manager.new_goal('t')
    manager.submit(a)
    assert run.started.wait(10)
    assert manager.deactivate('node deactivated') == [a.goal_id]
    assert a.done.is_set() and rec.finals(a.goal_id) == [(CANCELED, 'node deactivated')]
    assert not manager.active
    b = manager.new_goal('t')
    assert not manager.submit(b)
    assert b.state == FAILED and b.failure == 'inactive' and b.reason == 'node deactivated'
    assert manager.counts()['inactive'] == 1
    manager.activate()
    run.started.clear()
    c = manager.new_goal('t')
    assert manager.submit(c)
    assert run.started.wait(10)
    run.release.set()
    assert c.done.wait(10) and c.state == SUCCEEDED


def test_inactive_from_the_start():
    rec = Recorder()
    manager = GoalManager(rec, active=False, inactive_reason='not configured')
    goal = manager.new_goal('t')
    assert not manager.submit(goal)
    assert goal.state == FAILED and goal.failure == 'inactive'
    assert goal.reason == 'not configured'


def test_deactivate_with_a_separate_reason_for_later_goals():
    manager = GoalManager(Recorder())
    running = manager.new_goal('t')
    manager.submit(running)
    manager.deactivate('node deactivated', wait=0, refuse_reason='the node is inactive')
    assert running.state == CANCELED and running.reason == 'node deactivated'
    later = manager.new_goal('t')
    manager.submit(later)
    assert later.reason == 'the node is inactive'
