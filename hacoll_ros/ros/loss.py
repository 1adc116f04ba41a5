"""
Messages lost between a publisher and a subscription, from DDS sequence-number gaps.

A subscription callback that takes rclpy's message info gets the writer's
``publication_sequence_number`` (+1 per message; verified with rmw_fastrtps_cpp, the rmw of
this install; an rmw that does not provide it gives None). Every message that was published
but never reached the callback - lost on the wire or overwritten in a best-effort keep-last
queue - shows up as a gap. rclpy (Jazzy, 7.1) does not hand out the publisher's gid with the
message, so gaps cannot be attributed to a publisher: they are counted only while exactly one
publisher is matched (``lost``); messages received while several publishers (or none known)
are matched, or without a sequence number, are counted as ``untracked`` and add nothing to
``lost``. Messages lost after the last received one are counted when the next one arrives.

Before the first message: rmw_fastrtps_cpp numbers each publisher's messages from 1 (checked
on this install: a publisher that had sent 5 messages before a subscription existed delivered
its next one as #6, a second publisher in the same process started at #1). So when tracking
starts on a publisher's first received message ``seq``, its ``seq - 1`` earlier messages never
reached the callback; they are counted as ``lost_before_first``, separate from ``lost``
because they are not all losses of this node: a publisher that started before the
subscription existed (or before discovery matched the two) and published while nobody
listened shows up there too - for a best-effort sensor stream that is normal, for a replay
that should be complete it is data this node never saw. Tracking starts on the first message
received while exactly one publisher is matched and again after a sequence number that goes
backwards (a restarted or replaced publisher, whose first ``seq - 1`` messages count the same
way); after an untracked phase (several publishers) it restarts without counting, since
earlier messages of that publisher may have been received untracked. A repeated sequence
number counts nothing.

No rclpy import: the node passes the message info mapping and its subscription's publisher
count.
"""

from __future__ import annotations

from typing import Any, Mapping

__all__ = ['SequenceGapCounter', 'before_first_warning', 'loss_warning']


class SequenceGapCounter:
    """
    Count messages lost between one publisher and a subscription from sequence gaps.

    Feed every received message's ``publication_sequence_number`` and the number of matched
    publishers. Gaps are counted only while exactly one publisher is matched (the sequence
    numbers of several publishers interleave and rclpy gives no publisher id to separate
    them); everything else is counted as ``untracked``.

    Attributes
    ----------
    lost : int
        Messages found missing between tracked messages.
    lost_before_first : int
        Messages a publisher sent before the first one received from it (``seq - 1`` of that
        first message; see the module docstring for what it includes).
    untracked : int
        Messages received while gaps could not be tracked.
    last_before_first : int
        The ``lost_before_first`` found by the latest :meth:`update` (0 if none).

    """

    def __init__(self) -> None:
        self.lost = 0
        self.lost_before_first = 0
        self.untracked = 0
        self.last_before_first = 0
        self._last: int | None = None
        self._fresh = True      # the next tracked message is a publisher's first one seen

    def update(self, seq: int | None, publishers: int) -> int:
        """
        Account for one received message; returns the messages found lost before it.

        Parameters
        ----------
        seq
            The message's ``publication_sequence_number`` (None when the rmw gives none).
        publishers
            Publishers matched by the subscription when the message was taken.

        """
        self.last_before_first = 0
        if seq is None or publishers != 1:
            self.untracked += 1
            self._last = None
            self._fresh = False
            return 0
        last = self._last
        if last is not None and seq == last:
            return 0                                    # repeated number
        self._last = seq
        if last is None or seq < last:
            if (self._fresh or last is not None) and seq > 1:
                self.last_before_first = seq - 1
                self.lost_before_first += seq - 1
            self._fresh = False
            return 0
        gap = seq - last - 1
        self.lost += gap
        return gap

    def update_from_info(self, info: Mapping[str, Any] | None, publishers: int
                         ) -> tuple[int, int | None]:
        """:meth:`update` from rclpy's message info mapping; returns ``(gap, seq)``."""
        seq = info.get('publication_sequence_number') if info else None
        return self.update(seq, publishers), seq

    def stats(self) -> dict[str, int]:
        """Return ``lost``, ``lost_before_first`` and ``loss_untracked`` (``~/stats`` keys)."""
        return {'lost': self.lost, 'lost_before_first': self.lost_before_first,
                'loss_untracked': self.untracked}


def loss_warning(gap: int, seq: int | None, topic: str, total: int) -> str:
    """
    Text of the (throttled) warning a node logs when ``gap`` messages were lost on ``topic``.

    Parameters
    ----------
    gap
        Messages found lost before the message with sequence number ``seq``.
    seq
        Sequence number of the message that exposed the gap.
    topic
        The subscription's topic.
    total
        Messages lost on the subscription so far.

    """
    return (f'{gap} message(s) lost before publication #{seq} on {topic} ({total} in total): '
            'the node fell behind (raise queue_depth) or the network dropped them')


def before_first_warning(count: int, seq: int, topic: str, total: int) -> str:
    """
    Text of the (throttled) warning a node logs when a publisher's first message is ``seq > 1``.

    Parameters
    ----------
    count
        Messages the publisher sent before it (``seq - 1``).
    seq
        Sequence number of the first message received from the publisher.
    topic
        The subscription's topic.
    total
        ``lost_before_first`` of the subscription so far.

    """
    return (f'first message received on {topic} is publication #{seq}: the publisher\'s '
            f'{count} earlier message(s) never arrived ({total} in total; published before '
            'this node subscribed, or lost)')
