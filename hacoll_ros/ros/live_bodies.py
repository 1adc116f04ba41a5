"""
The live bodies of ``stomp_planner``: ``human/skeleton`` frames in, the tracker's state out.

A frame is checked by :func:`hacoll_ros.ros.conversions.checked_skeleton_frame` (the
workspace frame, its stamp judged against the node clock: ``too_old`` before
``max_skeleton_age``, ``future_stamp`` after ``max_future_stamp``, ``zero_stamp``,
``invalid_stamp``, malformed); a refused one is counted by reason (``skeletons.rejected_by``)
and the bodies are kept. An accepted frame updates the
:class:`~hacoll_ros.core.maps.layers.live_human.LiveHumans` (capsules, measured speed) and
its tracking delay (the stamp's age at arrival) enters the reaction time T_r of the speed and
separation monitor. No accepted frame (not even an empty one) for ``staleness_timeout`` s:
the tracker is ``silent`` and who is there is unknown (:meth:`LiveBodies.tracking_unknown`).

The counters are the ``skeletons`` section of the node's stats dict (and
``monitor.reaction_time_s`` / ``monitor.skeleton_age_p95_ms``), guarded by the node's lock.
"""

from __future__ import annotations

import collections
import threading
import time
from typing import Any, Callable, Mapping

import numpy as np

from hacoll_ros.core.maps.layers.live_human import BodyCapsules, LiveHumans
from hacoll_ros.ros.conversions import checked_skeleton_frame, SkeletonRejected


class LiveBodies:
    """The bodies of the last accepted skeleton frames and the tracker's state."""

    def __init__(self, lock: threading.RLock, mark_dirty: Callable[[], None]) -> None:
        self._lock = lock
        self._mark_dirty = mark_dirty
        #: The node's stats dict (its ``skeletons`` and ``monitor`` sections); None until
        #: :meth:`attach` (the parameter table's checks run before the node made it).
        self.stats: dict | None = None
        self.humans = LiveHumans()
        self.ages: collections.deque = collections.deque(maxlen=90)  # s, at arrival
        self.stamp: dict | None = None      # header.stamp of the last skeleton frame taken

    def attach(self, stats: dict) -> None:
        """Count into ``stats`` (the node's ``~/stats`` dict) from now on."""
        self.stats = stats

    def clear(self) -> None:
        """Forget the bodies (the node's cleanup)."""
        self.humans.clear()

    def __len__(self) -> int:
        return len(self.humans)

    def take(self, msg: Any, frame: str | None, now_ns: Callable[[], int], max_age: float,
             max_future: float) -> str | None:
        """
        Take the bodies of a ``human/skeleton`` frame into the live layer.

        ``frame``: the workspace frame (None before configure); ``now_ns``: the node clock
        (ROS time; /clock with use_sim_time), ns. Returns None when the frame was taken, else
        the warning (``skeleton refused (<code>): <reason>``) it was counted with.
        """
        stats = self.stats['skeletons']
        stats['received'] += 1
        self._mark_dirty()
        try:
            # the stamp's age by the node clock (ROS time; /clock with use_sim_time)
            bodies, stamp_ns = checked_skeleton_frame(
                msg, frame, now_ns=now_ns(), max_age=max_age, max_future=max_future)
        except SkeletonRejected as exc:
            code, reason = exc.code, str(exc)
        else:
            now = time.monotonic()
            age = (now_ns() - stamp_ns) * 1e-9
            with self._lock:
                if 0.0 <= age <= 5.0:          # a sane stamp: the tracking delay
                    self.ages.append(age)
                self.humans.update(bodies, stamp_ns * 1e-9, now)
                stats['accepted'] += 1
                stats['bodies'] = len(self.humans)
                stats['bodies_seen'] = self.humans.counts['bodies']
                self.tracking_state(now)
                self.stamp = {'sec': msg.header.stamp.sec,
                              'nanosec': msg.header.stamp.nanosec}
            return None
        stats['rejected'] += 1
        stats['rejected_by'][code] += 1
        stats['last_reason'] = f'skeleton refused ({code}): {reason}'
        return stats['last_reason']

    def version(self) -> tuple[int, dict | None]:
        """Return the bodies' version and the header.stamp of the frame that made it."""
        with self._lock:
            return self.humans.version, self.stamp

    def reaction_time(self, values: Mapping[str, Any]) -> float:
        """T_r, s: the configured delays plus the measured skeleton age (p95, <= 0.5 s)."""
        with self._lock:
            ages = list(self.ages)
        measured = min(float(np.percentile(ages, 95)), 0.5) if ages else 0.0
        t_r = float(values['prediction_horizon']) + float(values['lead_time']) + measured
        stats = self.stats
        if stats is not None:
            with self._lock:
                stats['monitor']['reaction_time_s'] = round(t_r, 4)
                stats['monitor']['skeleton_age_p95_ms'] = round(1e3 * measured, 2)
        return t_r

    def tracking_state(self, now: float | None = None) -> str:
        """Return the tracker's state ('ok', 'silent', 'never'); refresh it in ~/stats."""
        now = time.monotonic() if now is None else now
        with self._lock:
            state, since = self.humans.tracking(now), self.humans.since_frame(now)
            stats = self.stats['skeletons']
            if state != stats['tracking']:
                self._mark_dirty()
            stats['tracking'] = state
            stats['since_frame_s'] = None if since is None else round(since, 3)
            stats['silences'] = self.humans.counts['silences']
        return state

    def tracking_unknown(self, values: Mapping[str, Any]) -> str | None:
        """
        Why who is there is unknown: the monitor is on and the tracker is silent (else None).

        'silent': frames came, then none (not even an empty one) for ``staleness_timeout``
        s; whatever bodies were last seen, a person may be there. 'never' (no frame yet: no
        person sensor connected) gives None and a /diagnostics WARN.
        """
        if not (values['execute'] and values['monitor']) or self.tracking_state() != 'silent':
            return None
        since = self.stats['skeletons']['since_frame_s'] or 0.0
        return (f'the skeleton tracker is silent: no human/skeleton frame for {since:.1f} s '
                f'(staleness_timeout {values["staleness_timeout"]} s), whether a person is '
                'there is unknown')

    def capsules(self) -> BodyCapsules:
        """Return a snapshot of the live bodies (stale ones dropped and counted)."""
        with self._lock:
            dropped = self.humans.prune(time.monotonic())
            if dropped:
                stats = self.stats['skeletons']
                stats['dropped_stale'] += dropped
                stats['bodies'] = len(self.humans)
                self._mark_dirty()
            return self.humans.capsules()
