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
``lost``. A sequence number that does not go forward (a restarted publisher) restarts tracking
without counting. Messages lost after the last received one are counted when the next one
arrives.

No rclpy import: the node passes the message info mapping and its subscription's publisher
count.
"""

from __future__ import annotations

from typing import Any, Mapping

__all__ = ['SequenceGapCounter', 'loss_warning']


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
    untracked : int
        Messages received while gaps could not be tracked.

    """

    def __init__(self) -> None:
        self.lost = 0
        self.untracked = 0
        self._last: int | None = None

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
        if seq is None or publishers != 1:
            self.untracked += 1
            self._last = None
            return 0
        last, self._last = self._last, seq
        if last is None or seq <= last:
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
        """Return the counters as ``{'lost': ..., 'loss_untracked': ...}`` (``~/stats`` keys)."""
        return {'lost': self.lost, 'loss_untracked': self.untracked}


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
