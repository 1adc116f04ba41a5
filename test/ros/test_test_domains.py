"""choose_domain_id: each pytest process, and each pytest-xdist worker, on its own domain."""

import itertools

import pytest

from support.domains import CLAIMED_BY, choose_domain_id, OVERRIDE


def _claims(start=40):
    ids = itertools.count(start)
    return lambda: next(ids)


def test_a_run_alone_claims_an_id_and_says_it_claimed_it():
    env = {}
    assert choose_domain_id(env, _claims(), pid=7) == 40
    assert env == {OVERRIDE: '40', CLAIMED_BY: '7'}


def test_workers_do_not_inherit_the_id_their_controller_claimed():
    claim = _claims()
    controller = {}
    choose_domain_id(controller, claim, pid=7)
    workers = [dict(controller, PYTEST_XDIST_WORKER=f'gw{i}') for i in range(3)]
    ids = [choose_domain_id(env, claim, pid=8 + i) for i, env in enumerate(workers)]
    assert ids == [41, 42, 43]
    assert [env[OVERRIDE] for env in workers] == ['41', '42', '43']


def test_a_callers_id_is_kept_alone_and_offset_per_worker():
    def never():
        raise AssertionError('an explicit id is not claimed')
    assert choose_domain_id({OVERRIDE: '60'}, never, pid=7) == 60
    ids = [choose_domain_id({OVERRIDE: '60', 'PYTEST_XDIST_WORKER': f'gw{i}'}, never, pid=7)
           for i in range(4)]
    assert ids == [60, 61, 62, 63]


@pytest.mark.parametrize('env, match', [
    ({OVERRIDE: 'x'}, 'not an integer'),
    ({OVERRIDE: '100', 'PYTEST_XDIST_WORKER': 'gw2'}, 'outside 0..101'),
    ({OVERRIDE: '1', 'PYTEST_XDIST_WORKER': 'main'}, 'gw<N>'),
])
def test_bad_ids_are_refused_with_the_reason(env, match):
    with pytest.raises(ValueError, match=match):
        choose_domain_id(env, _claims(), pid=7)
