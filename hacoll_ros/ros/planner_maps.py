"""
The maps of ``stomp_planner``: the cost map and H in, the planner's tables made on arrival.

``human/costmap_grid`` (or the old dense cloud) is decoded by
:func:`hacoll_ros.ros.costmap_msg.decode_costmap` against the scene grid; a refused cloud is
counted by reason (``wrong_frame``, ``wrong_grid``, ``malformed``) and the last good map kept.
Each accepted map gets its version (the ``~/status`` ``map``: ``received``, ``stamp``,
``mode``, ``layers``, ``history``, ``occupied``) and is handed to the prepare thread, which
runs :meth:`Planner.prepare <hacoll_ros.core.planning.planner.Planner.prepare>` while no goal
runs. ``human/occupancy`` (H) is kept for ``map_timing``; its distance field is made on use.

The counters are the ``costmaps`` section of the node's stats dict, guarded by the node's lock.
"""

from __future__ import annotations

import threading
import time
from typing import Any, Callable

from hacoll_ros.core.execution.goal_run import PlanGoal
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.planning.map_timing import HumanDistance
from hacoll_ros.core.planning.planner import Planner
from hacoll_ros.ros.conversions import cloud_to_occupancy, GridMismatchError
from hacoll_ros.ros.costmap_msg import (decode_costmap, grid_description, grid_history,
                                        is_grid_cloud)


class PlannerMaps:
    """The latest accepted cost map (and whether a plan used it), H, the prepare thread."""

    def __init__(self, lock: threading.RLock, stats: dict, mark_dirty: Callable[[], None], *,
                 planner: Callable[[], Planner | None], busy: Callable[[], bool],
                 param: Callable[[str], Any], grid: Callable[[], VoxelGrid],
                 warn: Callable[[str], None], logger: Any) -> None:
        self._lock = lock
        self._stats = stats             # the node's stats dict (its costmaps section)
        self._mark_dirty = mark_dirty
        self._planner = planner         # the node's planner now (None before a robot model)
        self._busy = busy               # a goal plans or executes: no preparation now
        self._param = param             # mode, min_history, map_timing
        self._grid = grid               # the scene grid
        self._warn = warn               # throttled warning
        self._logger = logger
        self.costmap = None
        self.costmap_used = False       # has a plan used self.costmap?
        self.version: dict | None = None    # ~/status 'map' of self.costmap
        # map arrival -> Planner.prepare on its own thread (the executor is not blocked)
        self._prepare_job = None        # (planner, cost map, done event) not yet started
        self._prepare_wake = threading.Event()
        self._prepared = threading.Event()      # set: self.costmap's tables are made
        self._prepared.set()
        self._prepare_stop = False
        self._occupancy = None          # (H of human/occupancy, its HumanDistance or None)
        threading.Thread(target=self._prepare_worker, name='stomp_planner_prepare',
                         daemon=True).start()

    def clear(self) -> None:
        """Forget the maps (the node's cleanup; caller holds the lock)."""
        self.costmap, self.costmap_used = None, False
        self.version = None
        self.claim_prepare(None)
        self._occupancy = None

    def stop(self) -> None:
        """End the prepare thread."""
        self._prepare_stop = True
        self._prepare_wake.set()

    def on_costmap(self, msg: Any) -> None:
        """Take a ``human/costmap_grid`` cloud (refused ones counted, the last map kept)."""
        stats = self._stats['costmaps']
        stats['received'] += 1
        self._mark_dirty()
        t0 = time.perf_counter()
        try:
            grid_format = is_grid_cloud(msg)
            history = grid_history(msg) if grid_format else None
            costmap = decode_costmap(msg, expected=self._grid(),
                                     mode=None if grid_format else
                                     'occ' if self._param('mode') == 'occ' else 'occ_sdf')
        except GridMismatchError as exc:
            code, reason = exc.code, f'cost map refused ({exc.code}): {exc}'
        except Exception as exc:  # noqa: BLE001 - any malformed cloud is refused
            code, reason = 'malformed', f'cost map refused (malformed): {exc}'
        else:
            stats['last_decode_ms'] = round(1e3 * (time.perf_counter() - t0), 3)
            stats['shape'] = list(costmap.grid.shape)
            stats['format'] = 'grid' if grid_format else 'dense'
            stats['map_mode'] = costmap.mode
            stats['layers'] = grid_description(msg).get('layers') if grid_format else None
            stats['accepted'] += 1
            history, occupied = history if history is not None else (None, None)
            stamp = {'sec': msg.header.stamp.sec, 'nanosec': msg.header.stamp.nanosec}
            stats.update(stamp=stamp, history=history, occupied=occupied)
            if history is not None and history < int(self._param('min_history')):
                stats['without_history'] += 1
            with self._lock:
                if self.costmap is not None and not self.costmap_used:
                    stats['replaced_unused'] += 1
                self.costmap = costmap
                self.costmap_used = False
                self.version = {'received': stats['accepted'], 'stamp': stamp,
                                'mode': costmap.mode, 'layers': stats['layers'],
                                'history': history, 'occupied': occupied}
                self.schedule_prepare()
            return
        stats['rejected'] += 1
        stats['rejected_by'][code] += 1
        stats['last_reason'] = reason
        self._warn(reason + ' (the last good map is kept)')

    def use_costmap(self, costmap) -> None:
        """Count the first plan on ``costmap`` (``costmaps.used``)."""
        with self._lock:
            if self.costmap is costmap and not self.costmap_used:
                self.costmap_used = True
                self._stats['costmaps']['used'] += 1
                self._mark_dirty()

    def claim_prepare(self, costmap) -> None:
        """
        Drop the pending (not started) preparation, if ``costmap`` is None or its map.

        Its plan (or nobody, for a replaced map) makes the tables itself; caller holds the lock.
        """
        job = self._prepare_job
        if job is not None and (costmap is None or job[1] is costmap):
            self._prepare_job = None
            job[2].set()

    def schedule_prepare(self) -> None:
        """Hand the current planner and cost map to the prepare thread (caller holds the lock)."""
        planner = self._planner()
        if planner is None or self.costmap is None:
            return
        self.claim_prepare(None)            # a replaced map is not prepared any more
        self._prepared = threading.Event()
        self._prepare_job = (planner, self.costmap, self._prepared)
        self._prepare_wake.set()

    def _prepare_worker(self) -> None:
        """
        Run :meth:`Planner.prepare` for each new map (or planner) on this thread.

        Only while no goal runs (a running goal's plans and replans make their tables as
        before, never competing with a preparation for the cores), only the latest map (a
        map replaced before its turn is skipped), and after a preparation of d s the thread
        rests d s (at most 1 s), so maps that arrive faster (the ``live_human`` layer) take
        at most half a core. A goal waits for the preparation of its map while it runs
        (:meth:`wait_prepared`), and takes over one that has not started;
        ``costmaps.prepared`` counts the maps prepared.
        """
        while not self._prepare_stop:
            self._prepare_wake.wait(0.1)
            if self._busy():
                time.sleep(0.05)            # a goal plans or executes: not now
                continue
            with self._lock:
                job, self._prepare_job = self._prepare_job, None
                self._prepare_wake.clear()
            if job is None:
                continue
            planner, costmap, done = job
            t0 = time.perf_counter()
            try:
                planner.prepare(costmap, self._param('mode'))
            except Exception as exc:  # noqa: BLE001 - the plan then prepares it itself
                self._logger.error(f'preparing the cost map failed: {exc}')
            finally:
                done.set()
            took = time.perf_counter() - t0
            with self._lock:
                stats = self._stats['costmaps']
                stats['prepared'] += 1
                stats['last_prepare_ms'] = round(1e3 * took, 3)
                self._mark_dirty()
            time.sleep(min(took, 1.0))

    def wait_prepared(self, goal: PlanGoal, costmap) -> None:
        """Wait (worker thread) while the prepare thread makes ``costmap``'s tables."""
        with self._lock:
            self.claim_prepare(costmap)     # not started: this plan makes them itself
            done = self._prepared if self.costmap is costmap else None
        while done is not None and not done.wait(0.02) and not goal.cancel.is_set():
            pass

    def on_occupancy(self, msg: Any) -> None:
        """Keep H of ``human/occupancy`` for ``map_timing`` (its distance field made on use)."""
        try:
            counts = cloud_to_occupancy(msg, self._grid())
        except Exception as exc:  # noqa: BLE001 - a bad map is refused, the last one kept
            self._warn(f'occupancy map refused (the last one is kept): {exc}')
            return
        with self._lock:
            self._occupancy = (counts, None)

    def human_distance(self) -> HumanDistance | None:
        """Return the distance field of H > 0 for ``map_timing`` (None: off or no map yet)."""
        if not self._param('map_timing'):
            return None
        with self._lock:
            if self._occupancy is None:
                return None
            counts, field = self._occupancy
            if field is None:
                field = HumanDistance.from_counts(counts, self._grid())
                self._occupancy = (counts, field)
            return field
