"""The /diagnostics level rules, without ROS: counters of two reports in, level and reason out."""

import json

import pytest

from hacoll_ros.ros.diagnostics import (BAG_PLAYER_RULES, condition, COSTMAP_PUBLISHER_RULES,
                                        diagnose, ERROR, evaluate, flatten, fraction_above,
                                        increased, OCCUPANCY_MAPPER_RULES, OK,
                                        SESSION_RECORDER_RULES, SKELETON_INGEST_RULES,
                                        stale_input, STOMP_PLANNER_RULES, total, WARN)


def _ingest(**over):
    base = {'messages': 10, 'malformed': 0, 'published': 10, 'lost': 0, 'lost_before_first': 0,
            'loss_untracked': 0, 'accepted': 10, 'total_rejected': 0,
            'rejected': {'non_finite': 0, 'bone_length': 0}, 'inputs': 1,
            'input_publishers': 1, 'input_idle_s': 0.1, 'stale_after_s': 5.0}
    return {**base, **over}


def test_increase_since_the_last_report_warns_and_clears_on_the_next():
    rules = [increased('lost', WARN, 'message(s) lost')]
    first = {'lost': 0}
    second = {'lost': 4}
    assert evaluate(first, None, rules) == (OK, 'ok')
    level, message = evaluate(second, first, rules)
    assert level == WARN and message.startswith('4 message(s) lost since the last report')
    assert '(lost 4)' in message
    assert evaluate({'lost': 4}, second, rules)[0] == OK       # nothing new: recovered
    # the first report counts from zero (the node has counted nothing before it)
    assert evaluate({'lost': 2}, None, rules)[0] == WARN


def test_increase_of_a_per_reason_mapping_names_the_reasons():
    rule = increased('rejected', WARN, 'clouds rejected')
    level, message = rule({'rejected': {'wrong_frame': 3, 'malformed': 1}},
                          {'rejected': {'wrong_frame': 1, 'malformed': 1}})
    assert level == WARN
    assert message.startswith('2 clouds rejected since the last report: wrong_frame 2')
    assert 'malformed' not in message.split('(')[0]


def test_fraction_above_counts_only_this_report_and_needs_enough_input():
    rule = fraction_above('rejected', ('accepted', 'total_rejected'), 0.5, WARN, 'bodies')
    prev = {'accepted': 100, 'total_rejected': 0, 'rejected': {'bone_length': 0}}
    bad = {'accepted': 101, 'total_rejected': 3, 'rejected': {'bone_length': 3}}
    level, message = rule(bad, prev)
    assert level == WARN and message.startswith('3 of 4 bodies since the last report')
    assert 'bone_length 3' in message and 'more than 50%' in message
    fine = {'accepted': 104, 'total_rejected': 1, 'rejected': {'bone_length': 1}}
    assert rule(fine, prev) is None                              # 1 of 5
    assert rule(prev, prev) is None                              # nothing arrived
    assert fraction_above('rejected', 'accepted', 0.5, WARN, 'x', min_whole=10)(bad, prev) \
        is None


def test_evaluate_reports_the_worst_level_and_every_finding_worst_first():
    rules = [condition(lambda c, p: True, WARN, 'a warning'),
             condition(lambda c, p: True, ERROR, lambda c: f'an error ({c["x"]})'),
             condition(lambda c, p: False, ERROR, 'never')]
    assert evaluate({'x': 7}, None, rules) == (ERROR, 'an error (7); a warning')


def test_a_rule_that_raises_is_an_error_not_a_crash():
    def broken(current, previous):
        raise KeyError('oops')
    level, message = evaluate({}, None, [broken])
    assert level == ERROR and 'health rule failed' in message and 'oops' in message


def test_flatten_gives_dotted_keys_and_strings():
    values = dict(flatten({'b': {'y': 2, 'x': {'deep': 1.5}}, 'a': [1, 'two'], 'c': None,
                           'd': True, 'e': {}, 'f': 'text'}))
    assert values == {'a': json.dumps([1, 'two']), 'b.x.deep': '1.5', 'b.y': '2', 'c': '',
                      'd': 'true', 'e': '{}', 'f': 'text'}
    assert all(isinstance(v, str) for v in values.values())


def test_diagnose_returns_level_message_and_key_values():
    level, message, values = diagnose({'lost': 1, 'sub': {'n': 2}}, None,
                                      [increased('lost', WARN, 'lost')], 'fine')
    assert level == WARN and ('sub.n', '2') in values and ('lost', '1') in values
    assert diagnose({'lost': 0}, None, [increased('lost', WARN, 'lost')], 'fine')[:2] == \
        (OK, 'fine')


def test_total_sums_mappings_and_ignores_non_numbers():
    assert total({'r': {'a': 1, 'b': {'c': 2}}, 's': 'x', 'n': None}, 'r') == 3
    assert total({'s': 'x'}, 's') == 0 and total({}, 'missing.key') == 0


# -- the nodes' tables ----------------------------------------------------------------------
def test_ingest_ok_then_warn_on_each_kind_of_loss_then_ok():
    prev = _ingest()
    assert evaluate(_ingest(), prev, SKELETON_INGEST_RULES)[0] == OK
    for key, words in (('lost', 'lost on the input'),
                       ('lost_before_first', 'published before the first one received'),
                       ('loss_untracked', 'losses not tracked')):
        level, message = evaluate(_ingest(**{key: 5}), prev, SKELETON_INGEST_RULES)
        assert level == WARN and words in message and f'({key} 5)' in message
        assert evaluate(_ingest(**{key: 5}), _ingest(**{key: 5}), SKELETON_INGEST_RULES)[0] \
            == OK


def test_ingest_warns_on_a_high_rejection_rate_and_errors_without_input():
    prev = _ingest()
    cur = _ingest(messages=14, accepted=11, total_rejected=3, rejected={'non_finite': 3})
    level, message = evaluate(cur, prev, SKELETON_INGEST_RULES)
    assert level == WARN and '3 of 4 bodies rejected' in message and 'non_finite 3' in message
    level, message = evaluate(_ingest(inputs=0), prev, SKELETON_INGEST_RULES)
    assert level == ERROR and 'no input' in message


@pytest.mark.parametrize('publishers, idle, level', [(1, 6.0, WARN), (0, 60.0, OK),
                                                     (2, 4.0, OK)])
def test_stale_input_only_while_a_publisher_is_matched(publishers, idle, level):
    cur = _ingest(input_publishers=publishers, input_idle_s=idle)
    found, message = evaluate(cur, cur, SKELETON_INGEST_RULES)
    assert found == level, message
    if level == WARN:
        assert 'no tracker message for 6.0 s while 1 publisher(s) are matched' in message
    assert stale_input('x')({'input_idle_s': None, 'input_publishers': 1,
                             'stale_after_s': 1.0}, {}) is None


def test_mapper_rejections_saturation_and_staleness():
    prev = {'messages': 10, 'frames': 10, 'rejected': {'wrong_frame': 0, 'empty': 0},
            'lost': 0, 'saturated_increments': 0, 'input_publishers': 1, 'input_idle_s': 0.0,
            'stale_after_s': 5.0}
    assert evaluate(prev, prev, OCCUPANCY_MAPPER_RULES)[0] == OK
    cur = {**prev, 'messages': 14, 'rejected': {'wrong_frame': 3, 'empty': 0}}
    level, message = evaluate(cur, prev, OCCUPANCY_MAPPER_RULES)
    assert level == WARN and '3 of 4 skeleton messages rejected' in message
    assert 'wrong_frame 3' in message
    cur = {**prev, 'saturated_increments': 2}
    assert evaluate(cur, prev, OCCUPANCY_MAPPER_RULES)[0] == WARN
    cur = {**prev, 'input_idle_s': 9.0}
    level, message = evaluate(cur, prev, OCCUPANCY_MAPPER_RULES)
    assert level == WARN and 'no skeleton message for 9.0 s' in message


def test_costmap_publisher_warns_while_clouds_are_rejected():
    prev = {'received': 3, 'rejected': {'wrong_frame': 0, 'not_on_grid': 0}}
    cur = {'received': 4, 'rejected': {'wrong_frame': 0, 'not_on_grid': 1}}
    level, message = evaluate(cur, prev, COSTMAP_PUBLISHER_RULES)
    assert level == WARN and 'not_on_grid 1' in message and 'last good map is kept' in message
    assert evaluate(cur, cur, COSTMAP_PUBLISHER_RULES)[0] == OK


def test_costmap_publisher_warns_while_skeleton_frames_are_refused():
    """The live_human layer's input: a refused frame keeps the bodies and warns by reason."""
    prev = {'rejected': {}, 'skeletons': {'rejected_by': {'wrong_frame': 2, 'malformed': 0}}}
    cur = {'rejected': {}, 'skeletons': {'rejected_by': {'wrong_frame': 2, 'malformed': 1}}}
    level, message = evaluate(cur, prev, COSTMAP_PUBLISHER_RULES)
    assert level == WARN and 'malformed 1' in message and 'live bodies kept' in message
    assert 'wrong_frame' not in message
    assert evaluate(cur, cur, COSTMAP_PUBLISHER_RULES)[0] == OK


def _planner(accepted=1, robot='ur5e', mode='occ_sdf', **failed_by):
    return {'mode': mode, 'costmap_topic': '/human/costmap', 'robot': robot,
            'costmaps': {'accepted': accepted, 'rejected': 0, 'last_reason': ''},
            'joint_states': {'rejected': 0},
            'goals': {'failed': sum(failed_by.values()), 'failed_by': dict(failed_by)}}


def test_planner_no_cost_map_is_warn_and_error_once_goals_fail_for_it():
    level, message = evaluate(_planner(accepted=0), _planner(accepted=0), STOMP_PLANNER_RULES)
    assert level == WARN and message == 'no cost map yet on /human/costmap'
    failing = _planner(accepted=0, no_cost_map=1)
    level, message = evaluate(failing, _planner(accepted=0), STOMP_PLANNER_RULES)
    assert level == ERROR and message.startswith('goals fail: no cost map yet')
    assert evaluate(failing, failing, STOMP_PLANNER_RULES)[0] == WARN   # no new failure
    assert evaluate(_planner(no_cost_map=1), failing, STOMP_PLANNER_RULES)[0] == OK
    # rrt needs no cost map
    assert evaluate(_planner(accepted=0, mode='rrt'), None, STOMP_PLANNER_RULES)[0] == OK


def test_planner_refused_maps_and_missing_robot():
    prev = _planner()
    cur = _planner()
    cur['costmaps'].update(rejected=2, last_reason='cost map refused (wrong_grid): shape')
    level, message = evaluate(cur, prev, STOMP_PLANNER_RULES)
    assert level == WARN and '2 cost map(s) refused' in message
    level, message = evaluate(_planner(robot=None, no_robot_model=1), _planner(robot=None),
                              STOMP_PLANNER_RULES)
    assert level == ERROR and 'no robot model' in message
    assert evaluate(_planner(robot=None), None, STOMP_PLANNER_RULES)[0] == WARN


@pytest.mark.parametrize('path, level, words', [
    ('monitor.separation_violations', ERROR, 'monitored goal(s) failed: the moving arm came '
     'within separation_distance'),
    ('monitor.emergency_holds', ERROR, 'stop(s) that no brake within the joint limits fitted'),
    ('goals.failed_by.not_stopped', ERROR, 'goal(s) failed: the moving arm could not be stopped'),
    ('monitor.preemption_waits', WARN, 'preempting goal(s) waited for the arm to come to rest'),
])
def test_planner_reports_unprotected_people_and_stops_that_could_not_be_made(path, level, words):
    prev = _planner()
    prev['monitor'] = {'separation_violations': 0, 'emergency_holds': 0, 'preemption_waits': 0}
    assert evaluate(prev, prev, STOMP_PLANNER_RULES)[0] == OK
    cur = _planner(not_stopped=1) if path.startswith('goals') else _planner()
    cur['monitor'] = dict(prev['monitor'])
    if path.startswith('monitor'):
        cur['monitor'][path.split('.')[1]] = 1
    got, message = evaluate(cur, prev, STOMP_PLANNER_RULES)
    assert got == level and message.startswith(f'1 {words}'), message
    assert evaluate(cur, cur, STOMP_PLANNER_RULES)[0] == OK          # nothing new since


@pytest.mark.parametrize('path, words', [
    ('monitor.stops', 'stop(s) sent to the arm for a predicted intrusion'),
    ('monitor.not_followed', 'monitored goal(s) failed: the arm did not follow the trajectory '
     'sent (not_followed'),
    ('monitor.execution_timeouts', 'monitored goal(s) failed: the arm did not reach the goal '
     'in time (execution_timeout'),
])
def test_planner_warns_on_stops_and_failed_executions_since_the_last_report(path, words):
    section, key = path.split('.')
    prev = _planner()
    prev[section] = {'stops': 1, 'not_followed': 0, 'execution_timeouts': 0, 'replans': 0}
    assert evaluate(prev, prev, STOMP_PLANNER_RULES)[0] == OK        # nothing new
    cur = _planner()
    cur[section] = {**prev[section], key: prev[section][key] + 2}
    cur['monitor']['replans'] = 5                                     # a replan alone is fine
    level, message = evaluate(cur, prev, STOMP_PLANNER_RULES)
    assert level == WARN and message.startswith(f'2 {words}'), message
    assert f'({path} {prev[section][key] + 2})' in message
    assert evaluate(cur, cur, STOMP_PLANNER_RULES)[0] == OK          # stopped growing: OK
    replans = {**prev, 'monitor': {**prev['monitor'], 'replans': 3}}
    assert evaluate(replans, prev, STOMP_PLANNER_RULES)[0] == OK


def test_planner_warns_on_refused_skeleton_frames_naming_the_reasons():
    prev = _planner()
    prev['skeletons'] = {'received': 10, 'rejected': 0,
                         'rejected_by': {'wrong_frame': 0, 'malformed': 0, 'invalid_stamp': 0}}
    cur = _planner()
    cur['skeletons'] = {'received': 13, 'rejected': 3,
                        'rejected_by': {'wrong_frame': 2, 'malformed': 0, 'invalid_stamp': 1}}
    level, message = evaluate(cur, prev, STOMP_PLANNER_RULES)
    assert level == WARN and message.startswith('3 skeleton frame(s) refused')
    assert 'invalid_stamp 1, wrong_frame 2' in message and 'skeletons.rejected' in message
    assert evaluate(cur, cur, STOMP_PLANNER_RULES)[0] == OK


def test_planner_warns_on_old_future_and_unstamped_skeleton_frames():
    prev = _planner()
    prev['skeletons'] = {'rejected_by': {'too_old': 0, 'future_stamp': 0, 'zero_stamp': 0}}
    cur = _planner()
    cur['skeletons'] = {'rejected_by': {'too_old': 4, 'future_stamp': 1, 'zero_stamp': 2}}
    level, message = evaluate(cur, prev, STOMP_PLANNER_RULES)
    assert level == WARN and message.startswith('7 skeleton frame(s) refused')
    assert 'future_stamp 1, too_old 4, zero_stamp 2' in message


@pytest.mark.parametrize('state, monitoring, words', [
    ('silent', True, 'the skeleton tracker is silent: no human/skeleton frame for 2.5 s: '
     'whether a person is there is unknown'),
    ('never', True, 'monitor on, no skeleton frame received yet'),
    ('ok', True, None), ('silent', False, None), ('never', False, None),
])
def test_planner_warns_while_the_tracker_is_silent_or_never_heard(state, monitoring, words):
    cur = {**_planner(), 'monitoring': monitoring,
           'skeletons': {'tracking': state, 'since_frame_s': 2.5}}
    level, message = evaluate(cur, cur, STOMP_PLANNER_RULES)
    if words is None:
        assert level == OK, message
    else:
        assert level == WARN and message.startswith(words), message


def test_planner_warns_on_goals_failed_tracking_lost():
    prev, cur = _planner(), _planner(tracking_lost=1)
    level, message = evaluate(cur, prev, STOMP_PLANNER_RULES)
    assert level == WARN and message.startswith('1 monitored goal(s) failed: the skeleton '
                                                'tracker was silent (tracking_lost)')
    assert evaluate(cur, cur, STOMP_PLANNER_RULES)[0] == OK


def test_costmap_publisher_warns_while_its_tracker_is_silent():
    cur = {'rejected': {}, 'live_layer': True,
           'skeletons': {'tracking': 'silent', 'since_frame_s': 3.0}}
    level, message = evaluate(cur, cur, COSTMAP_PUBLISHER_RULES)
    assert level == WARN and 'silent: no human/skeleton frame for 3.0 s' in message
    assert 'keeps drawing the last bodies' in message
    never = {**cur, 'skeletons': {'tracking': 'never'}}
    assert 'no skeleton frame received yet' in evaluate(never, never,
                                                        COSTMAP_PUBLISHER_RULES)[1]
    for quiet in ({**cur, 'live_layer': False}, {**cur, 'skeletons': {'tracking': 'ok'}}):
        assert evaluate(quiet, quiet, COSTMAP_PUBLISHER_RULES)[0] == OK


def test_recorder_write_errors_are_error_then_warn():
    base = {'state': 'recording', 'messages': 5, 'topics': {}, 'skipped': {},
            'reindex_failed': {}, 'write_errors': 0, 'last_write_error': ''}
    assert evaluate(base, base, SESSION_RECORDER_RULES)[0] == OK
    bad = {**base, 'write_errors': 3, 'last_write_error': '/x: No space left on device'}
    level, message = evaluate(bad, base, SESSION_RECORDER_RULES)
    assert level == ERROR and '3 message(s) could not be written' in message
    level, message = evaluate(bad, bad, SESSION_RECORDER_RULES)
    assert level == WARN and 'No space left on device' in message
    skipped = {**base, 'skipped': {'/odd': 'type pkg/msg/Odd not importable in Python'}}
    level, message = evaluate(skipped, base, SESSION_RECORDER_RULES)
    assert level == WARN and '/odd' in message


def test_player_nothing_played_is_error_read_problems_warn():
    base = {'state': 'playing', 'published': 5, 'read_problems': 0, 'skipped': {},
            'unacked_topics': []}
    assert evaluate(base, None, BAG_PLAYER_RULES)[0] == OK
    assert evaluate({**base, 'state': 'done', 'published': 0}, None, BAG_PLAYER_RULES)[0] \
        == ERROR
    level, message = evaluate({**base, 'read_problems': 2}, None, BAG_PLAYER_RULES)
    assert level == WARN and 'partly unreadable' in message
    unacked = {**base, 'state': 'done', 'unacked_topics': ['/a', '/b'],
               'topics': {'/a': {'subscribers': 2}, '/b': {'subscribers': 0}}}
    level, message = evaluate(unacked, None, BAG_PLAYER_RULES)
    assert level == WARN
    assert 'not every reliable subscriber acknowledged everything (DDS gives no count): /a' \
        in message
    assert 'no subscriber matched at the end, nothing acknowledged: /b' in message
