"""Bursts of messages from a reliable publisher to a node that counts losses in ``~/stats``."""

from __future__ import annotations

from dataclasses import dataclass
import time
from typing import Callable, Sequence

from support.ros import spin_until


@dataclass
class Burst:
    """What :func:`publish_burst` did: ``stats`` when the burst began, messages sent since."""

    base: dict
    sent: int


def publish_burst(node, pub, payloads: Sequence[bytes], stats: dict, n_burst: int = 600,
                  rate: float | None = None,
                  settled: Callable[[], bool] = lambda: True) -> Burst:
    """Publish ``n_burst`` messages and slow sentinels until all are received or counted lost.

    ``payloads`` are serialized messages published in turn (cycling, counted from the first
    warm-up message); ``stats`` is the node's latest ``~/stats`` mapping (``messages``,
    ``lost``, ``loss_untracked``), kept up to date by a subscription spun on ``node``. First
    warm-up messages until the node tracks the publisher's sequence numbers (asserted), then the
    burst at ``rate`` Hz (``None``: as fast as possible), then up to 50 sentinels, 0.3 s apart,
    until ``messages + lost`` has grown by everything sent and ``settled()`` holds.
    """
    count = 0

    def publish():
        nonlocal count
        pub.publish(payloads[count % len(payloads)])
        count += 1

    def seen():  # lost_before_first: warm-up messages sent before discovery matched us
        return stats['messages'] + stats['lost'] + stats.get('lost_before_first', 0)

    for _ in range(50):  # until the node tracks our sequence numbers (it has discovered us)
        publish()
        if spin_until(node, lambda: stats['messages'] > stats['loss_untracked'], 0.2):
            break
    assert stats['messages'] > stats['loss_untracked'], stats
    spin_until(node, lambda: seen() == count, 5.0)
    base, n0 = dict(stats), count
    base_seen = seen()
    start = time.perf_counter()
    for k in range(n_burst):
        publish()
        if rate is not None:
            delay = start + (k + 1) / rate - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
    # Slow sentinels: the last one received exposes every loss before it.
    for _ in range(50):
        if spin_until(node, lambda: seen() - base_seen == count - n0
                      and settled(), 0.3):
            break
        publish()
    return Burst(base, count - n0)


def publish_after_early(node, pub, msg, stats: dict, sent: int, log) -> int:
    """Publish ``msg`` until the node received one, then 5 more; return the total sent.

    For publishers that already sent ``sent`` messages before the node existed: asserts that
    every message is received or counted (``messages + lost + lost_before_first == sent``) and
    that nothing was untracked. ``log`` is the node's log file (shown on failure).
    """
    assert spin_until(node, lambda: bool(stats) and pub.get_subscription_count() > 0,
                      30.0), log.read_text()
    for _ in range(50):
        pub.publish(msg)
        sent += 1
        if spin_until(node, lambda: stats['messages'] > 0, 0.3):
            break
    for _ in range(5):
        pub.publish(msg)
        sent += 1
    assert spin_until(node, lambda: stats['messages'] + stats['lost']
                      + stats['lost_before_first'] == sent, 10.0), (stats, sent)
    assert stats['loss_untracked'] == 0, stats
    return sent
