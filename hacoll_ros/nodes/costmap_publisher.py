"""
costmap_publisher: the combined cost map (eqs. 2-7) from H and the scene's obstacles.

Subscribes
    ``human/occupancy`` (remap it; deprecated: ``input_topic``): the sparse PointCloud2 of
    ``occupancy_mapper`` (fields x, y, z FLOAT32 at voxel centres, count UINT32). LATCHED_QOS.
    A cloud whose frame differs from the scene grid's, or whose points are not voxel centres
    of the grid, is rejected (logged, counted) and the last good map is kept.

    ``human/skeleton`` (``sensor_msgs/PointCloud2`` of ``skeleton_ingest``, SENSOR_QOS), only
    while ``layers`` lists ``live_human``: the live bodies
    (:class:`hacoll_ros.core.maps.layers.live_human.LiveHumans`) the layer draws. A frame in
    another frame than the grid's (``wrong_frame``), with ``nanosec >= 1e9``
    (``invalid_stamp``), malformed (truncated, missing fields, non-finite points:
    ``malformed``), or whose header stamp is not now by the node clock (``zero_stamp``,
    ``too_old``: older than ``max_skeleton_age``, ``future_stamp``: later than
    ``max_future_stamp``) is refused and counted (``skeletons.rejected_by``; the checks are
    :func:`hacoll_ros.ros.conversions.checked_skeleton_frame`, as ``stomp_planner``'s), the
    last good bodies kept. A body unseen for ``staleness_timeout`` s while frames (possibly
    empty) come is dropped (``skeletons.dropped_stale``) and the map republished without it.
    A tracker that sent no accepted frame for ``staleness_timeout`` s is silent
    (``skeletons.tracking``: ok, silent, never): who is there is unknown, so the last bodies
    stay drawn until frames come again (a planner that reads this map must not take the
    space of a person who may still be there for free; /diagnostics WARN while silent).

Publishes (all LATCHED_QOS: reliable, transient local, depth 1)
    ``human/costmap_grid`` (remap it; deprecated: ``grid_topic``): the planner-facing map, a
    compact, self-describing ``sensor_msgs/PointCloud2`` (format ``hacoll_grid=1``, 4 bytes per
    voxel: one FLOAT32 ``cost`` field, organized nx*ny rows of nz voxels, grid shape, origin,
    resolution, mode, layer list and history (``history``: the sum of the counts H it was
    built from, 0 for the obstacles-only start map; ``occupied``: voxels with H > 0) in
    zero-count ``key=value`` fields, frame in the header;
    :mod:`hacoll_ros.ros.costmap_msg`). ``stomp_planner`` subscribes to it.

    ``human/costmap`` (remap it; deprecated: ``costmap_topic``), only with ``dense_costmap``
    true: the old dense cloud, every voxel in C order with fields ``x, y, z, cost`` (FLOAT32, 16
    bytes per voxel); ``stomp_planner`` still reads it when its ``human/costmap_grid`` input is
    remapped there.

    ``human/costmap_cloud`` (remap; deprecated: ``cloud_topic``): ``sensor_msgs/PointCloud2`` with
    fields ``x, y, z, cost`` (FLOAT32) of the voxels whose cost is above ``cloud_threshold``,
    for RViz/Foxglove.

    ``~/stats``: ``std_msgs/String`` JSON counters, LATCHED_QOS: ``received``, ``unchanged``
    (clouds equal to the current H, not recomputed), ``rejected`` (occupancy clouds by reason:
    ``wrong_frame``, ``not_on_grid``, ``malformed``), ``builds``, ``published`` (grid maps),
    ``published_dense`` (old dense clouds), ``last_build_ms``, ``mode`` (``occ``,
    ``occ_sdf`` or ``custom``), ``layers`` (the layer list), ``layer_updates`` (recomputations
    per layer: a layer that is current, e.g. ``obstacles`` when only H changed, is not
    recomputed); ``live_layer`` (true while ``human/skeleton`` is subscribed),
    ``live_builds`` (rebuilds for a change of the live bodies alone), ``last_live_build_ms``,
    ``skeletons``: ``received``, ``accepted``, ``rejected``, ``rejected_by`` (``wrong_frame``,
    ``malformed``, ``invalid_stamp``, ``zero_stamp``, ``too_old``, ``future_stamp``),
    ``last_reason``, ``bodies`` (live now), ``bodies_seen``, ``dropped_stale``, ``tracking``
    (ok, silent, never), ``since_frame_s`` (s since the last accepted frame, null before
    one), ``silences`` (silences of the tracker that ended).

Cost layers: the parameter ``layers`` (string array, ``name[:rule[:weight]]`` entries, see
``docs/cost_layers.md``) lists them in combination order; empty = the preset ``mode`` (``occ``
= occupancy + obstacles, eq. 6; ``occ_sdf`` = penetration + obstacles, eq. 7). The ``keepout``
layer reads the scene's ``keepout`` boxes; the ``live_human`` layer the live bodies of
``human/skeleton``: its cost in every voxel within link radius + d_p of a live link axis, d_p =
``separation_distance`` + v_h * ``prediction_horizon`` (parameters as ``stomp_planner``'s, same
names, defaults and checks, plus ``staleness_timeout``, ``max_human_speed`` and
``speed_window``; this node has no robot, so the horizon is ``prediction_horizon`` alone,
without the planner's ``lead_time`` and stopping time). A change of the live bodies rebuilds
the map at most ``live_rate`` times a second (Hz, default 5; a change waits at most 1.5 /
``live_rate`` s), and only ``live_human`` and the combination are recomputed: the layers of H
and of the scene stay cached.

    ``/diagnostics``: ``diagnostic_msgs/DiagnosticArray``, every ``diagnostics_period`` s, one
    status (OK / WARN / ERROR with the reasons, these counters as key-values plus
    ``lifecycle_state``; the OK message names the state when the node is not active); the
    level rules are :data:`hacoll_ros.ros.diagnostics.COSTMAP_PUBLISHER_RULES`. It is made at
    construction, so it reports in every lifecycle state.

Lifecycle (``rclpy.lifecycle``, :class:`hacoll_ros.ros.lifecycle.ManagedNode`): configure
loads the scene, builds the layers and creates the topics; activate publishes the map of the
latest H (and every later change); deactivate stops publishing (an H received meanwhile is
kept and used at the next activation); cleanup destroys the topics. With ``autostart`` (default
true) the node configures and activates itself at start; with ``autostart:=false`` it waits
in ``unconfigured`` for ``~/change_state`` (``bringup`` does that).

At activation the cost map of the current H (at first an empty H: obstacles only) is
published, so a planner always finds a map. The cost map is recomputed only when H differs
from the last one used, when the live bodies drawn by ``live_human`` change (a body moved,
came, went stale, or its d_p changed with a parameter), or when a parameter that shapes it
(``mode``, ``layers``, ``empty_value``, ``occupied_min_count``, ``sdf_units``) changes at run
time. While
inactive the live bodies are still taken (and dropped when stale); the map of the latest ones
is published at the next activation.
"""

from __future__ import annotations

import json
import time
from typing import Any, Mapping

import numpy as np
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String

from hacoll_ros.core.maps.cost_layers import CostLayerOptions, LayeredCostmap
from hacoll_ros.core.errors import GridError, HacollError
from hacoll_ros.core.maps.layers import available_layers
from hacoll_ros.core.maps.layers.live_human import LiveHumanOptions, LiveHumans
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.ros import names
from hacoll_ros.ros.conversions import (checked_skeleton_frame, cloud_to_occupancy,
                                        costmap_threshold_cloud, costmap_to_cloud, MessageError,
                                        SKELETON_REJECTIONS, SkeletonRejected)
from hacoll_ros.ros.costmap_msg import costmap_to_grid_cloud
from hacoll_ros.ros.diagnostics import COSTMAP_PUBLISHER_RULES, NodeDiagnostics
from hacoll_ros.ros.lifecycle import ManagedNode, SUCCESS
from hacoll_ros.ros.node_main import run_node
from hacoll_ros.ros.params import (finite_vector, LIVE_BODY_PARAMS, non_negative, one_of,
                                   ParameterTable, ParamSpec, positive)
from hacoll_ros.ros.qos import LATCHED_QOS, SENSOR_QOS

NODE_NAME = 'costmap_publisher'
MODES = ('occ', 'occ_sdf')
_SHAPING = ('mode', 'layers', 'empty_value', 'occupied_min_count', 'sdf_units')
#: The layer fed from ``human/skeleton`` (its parameters below are those of ``stomp_planner``).
LIVE_LAYER = 'live_human'
_LIVE = ('separation_distance', 'prediction_horizon', 'staleness_timeout', 'max_human_speed',
         'speed_window')


def _finite_number(value: Any) -> str | None:
    return None if finite_vector(1)([value]) is None else 'must be a finite number'


def _sdf_units(value: Any) -> str | None:
    from hacoll_ros.core.maps.cost_layers import check_sdf_units
    from hacoll_ros.core.errors import ConfigError
    try:
        check_sdf_units(value)
    except ConfigError as exc:
        return str(exc)
    return None


def _min_count(value: Any) -> str | None:
    return None if isinstance(value, int) and value >= 1 else 'must be an integer >= 1'


PARAMS = (
    ParamSpec('scene_file', '', "scene YAML giving grid and obstacles; '' = bundled "
              'config/scene.yaml', read_only=True),
    ParamSpec('mode', 'occ_sdf', 'cost of eq. (6) occ or eq. (7) occ_sdf (the preset used '
              'when layers is empty)', check=one_of(*MODES), constraints=' | '.join(MODES)),
    ParamSpec('layers', [], 'cost layers in combination order, name[:rule[:weight]] with rule '
              f'add | max | overwrite (layers: {", ".join(available_layers())}); empty = the '
              'preset mode', array_type='string_array'),
    ParamSpec('empty_value', 0.9, 'occH of a voxel where no human was seen (eq. 2)',
              check=_finite_number),
    ParamSpec('occupied_min_count', 1, 'H count from which a voxel is human-occupied (for the '
              'signed distance of eq. 3)', check=_min_count, constraints='>= 1'),
    ParamSpec('sdf_units', '0.05', "length of one unit of the sdf inside eq. (3)'s atan: a "
              "length in m, 'm' (metres) or 'voxels' (a task's cost.sdf_units; "
              'docs/cost_layers.md)', check=_sdf_units, constraints="> 0 m | m | voxels"),
    ParamSpec('cloud_threshold', 0.5, 'voxels with cost above this go to human/costmap_cloud',
              check=_finite_number),
    ParamSpec('input_topic', '', names.deprecated_topic_description(names.OCCUPANCY),
              read_only=True),
    ParamSpec('grid_topic', '', names.deprecated_topic_description(names.COSTMAP_GRID),
              read_only=True),
    ParamSpec('dense_costmap', False, 'also publish the old dense x, y, z, cost cloud '
              '(16 B/voxel) on human/costmap', read_only=True),
    ParamSpec('costmap_topic', '', names.deprecated_topic_description(names.COSTMAP),
              read_only=True),
    ParamSpec('cloud_topic', '', names.deprecated_topic_description(names.COSTMAP_CLOUD),
              read_only=True),
    ParamSpec('log_throttle', 5.0, 'at most one rejection warning per this many seconds',
              check=positive),
    # -- the live_human layer (only with live_human in layers; names as stomp_planner's) --
    ParamSpec('live_rate', 5.0, 'with the live_human layer: at most this many cost-map '
              'rebuilds per second for changes of the live bodies of human/skeleton, Hz (the '
              'stale ones are dropped at this rate too)', check=positive, constraints='> 0'),
    ParamSpec('separation_distance', 0.15, 'C, least robot/body surface gap, m (live_human '
              'marks link radius + d_p around each live link axis)', check=non_negative,
              constraints='>= 0'),
    ParamSpec('prediction_horizon', 0.1, 'd_p = C + v_h * prediction_horizon, s (this node has '
              'no robot: stomp_planner adds its lead_time and stopping time; set this to the '
              'sum to draw the planner\'s d_p)', check=non_negative, constraints='>= 0'),
    *LIVE_BODY_PARAMS,
)


def layer_options(values: Mapping[str, Any]) -> CostLayerOptions:
    """Build the ``CostLayerOptions`` the parameter ``values`` describe (ConfigError)."""
    layers = tuple(str(v) for v in values.get('layers') or () if str(v).strip())
    return CostLayerOptions(mode=values['mode'], layers=layers,
                            empty_value=float(values['empty_value']),
                            occupied_min_count=int(values['occupied_min_count']),
                            sdf_units=values.get('sdf_units'))


def live_options(values: Mapping[str, Any]) -> LiveHumanOptions:
    """Build the ``LiveHumanOptions`` of the live_human layer from the parameter ``values``."""
    return LiveHumanOptions(**{name: float(values[name]) for name in _LIVE})


def _cross_check(values: Mapping[str, Any]) -> str | None:
    try:
        layer_options(values)
        live_options(values)
    except HacollError as exc:
        return str(exc)
    return None


class CostmapPublisherNode(ManagedNode):
    """Rebuild and publish the cost map whenever H, the live bodies or the cost mode change."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self.params = ParameterTable(self, PARAMS, cross_check=_cross_check,
                                     on_change=self._on_change)
        self._options = layer_options(self.params.values)
        self._scene: Scene | None = None
        self._layered: LayeredCostmap | None = None
        self._costmap = None
        self._active = False
        self._counts = {'received': 0, 'unchanged': 0, 'builds': 0, 'published': 0,
                        'published_dense': 0, 'last_build_ms': 0.0}
        self._layer_updates: dict[str, int] = {}
        self._rejected = {'wrong_frame': 0, 'not_on_grid': 0, 'malformed': 0}
        # the live_human layer: bodies of human/skeleton, fed only when the layer is listed
        self._humans = LiveHumans(live_options(self.params.values))
        self._skeletons = {'received': 0, 'accepted': 0, 'rejected': 0,
                           'rejected_by': dict.fromkeys(SKELETON_REJECTIONS, 0),
                           'last_reason': '', 'bodies': 0, 'bodies_seen': 0,
                           'dropped_stale': 0}
        self._counts.update(live_builds=0, last_live_build_ms=0.0)
        self._skeleton_sub = self._live_timer = None
        self._tracking_seen = 'never'           # the tracking state ~/stats last showed
        self._live_key: tuple | None = None     # the live bodies the published map holds
        self._live_built = -float('inf')        # monotonic time of the last live rebuild, s
        self._stats_dirty = False
        self._stats_at = -float('inf')          # monotonic time of the last ~/stats, s
        # Made before start(): not released on cleanup, reports in every lifecycle state.
        self._diagnostics = NodeDiagnostics(
            self, self.params, 'cost map', self.lifecycle_counters(self.stats),
            COSTMAP_PUBLISHER_RULES, ok_message=self.lifecycle_message(
                lambda c: f'{c["builds"]} cost map builds, {c["published"]} published'))
        self.start()

    # -- lifecycle -----------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Load the scene, build the layers, create the publishers and the subscription."""
        return self.transition('configure', self._configure, undo=self._release)

    def _configure(self) -> None:
        self.mark_entities()
        self._scene = Scene.load(self.params['scene_file'] or None)
        self._grid = self._scene.grid
        self._options = layer_options(self.params.values)
        self._H = np.zeros(self._grid.shape, dtype=np.int64)
        self._layered = self._make_layered()
        self._skeleton_sub = self._live_timer = None

        self._grid_pub = self.create_lifecycle_publisher(
            PointCloud2, names.deprecated_topic_parameter(
                self, self.params, 'grid_topic', names.COSTMAP_GRID), LATCHED_QOS)
        self._costmap_pub = None
        if self.params['dense_costmap']:
            self._costmap_pub = self.create_lifecycle_publisher(
                PointCloud2, names.deprecated_topic_parameter(
                    self, self.params, 'costmap_topic', names.COSTMAP), LATCHED_QOS)
        self._cloud_pub = self.create_lifecycle_publisher(
            PointCloud2, names.deprecated_topic_parameter(
                self, self.params, 'cloud_topic', names.COSTMAP_CLOUD), LATCHED_QOS)
        self._stats_pub = self.create_publisher(String, '~/stats', LATCHED_QOS)
        self.create_subscription(PointCloud2, names.deprecated_topic_parameter(
            self, self.params, 'input_topic', names.OCCUPANCY), self._on_occupancy, LATCHED_QOS)
        self._sync_live()
        self._publish_stats()

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Publish the cost map of the latest H, and every change from now on."""
        result = super().on_activate(state)        # enables the lifecycle publishers
        self._active = True
        self._rebuild()
        dense = f' and {self._costmap_pub.topic_name}' if self._costmap_pub else ''
        live = (f', live bodies from {self._skeleton_sub.topic_name}'
                if self._skeleton_sub is not None else '')
        self.get_logger().info(
            f'cost map ({self._layered.mode}: {self._layered.label}) on grid '
            f'{self._grid.shape} @ {self._grid.resolution} m in {self._grid.frame!r}, '
            f'{len(self._scene.obstacles)} obstacles, {len(self._scene.keepout)} keep-out '
            f'boxes{live} -> {self._grid_pub.topic_name}{dense}')
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop publishing; the latest H is still kept and used on the next activation."""
        self._active = False
        self.get_logger().info('deactivated: no cost maps are published until activated')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Destroy the publishers and the subscription, drop the scene and the map."""
        self._release()
        return SUCCESS

    def _release(self) -> None:
        self._active = False
        self.release_entities()
        self._scene = self._layered = self._costmap = None
        self._skeleton_sub = self._live_timer = None
        self._humans.clear()
        self._skeletons['bodies'] = 0
        self._live_key = None

    def _make_layered(self) -> LayeredCostmap:
        layered = LayeredCostmap(self._grid, self._options, self._scene.obstacles,
                                 self._scene.keepout)
        layered.context.set('live_humans', self._humans)
        self._live_key = None       # a new layer has not drawn the bodies yet
        return layered

    def _has_live_layer(self) -> bool:
        return self._layered is not None and any(
            spec.name == LIVE_LAYER for spec in self._layered.specs)

    def _sync_live(self, rate_changed: bool = False) -> None:
        """Subscribe human/skeleton (and run the live timer) exactly while live_human is listed."""
        wanted = self._has_live_layer()
        if self._live_timer is not None and (rate_changed or not wanted):
            self.destroy_timer(self._live_timer)
            self._live_timer = None
        if self._skeleton_sub is not None and not wanted:
            self.destroy_subscription(self._skeleton_sub)
            self._skeleton_sub = None
            self._humans.clear()    # not fed any more: old bodies would come back stale
            self._skeletons['bodies'] = 0
            self.get_logger().info(f'no {LIVE_LAYER} layer: {names.SKELETON} unsubscribed')
        if not wanted:
            return
        if self._skeleton_sub is None:
            self._skeleton_sub = self.create_subscription(
                PointCloud2, names.SKELETON, self._on_skeleton, SENSOR_QOS)
        if self._live_timer is None:
            self._live_timer = self.create_timer(0.5 / float(self.params['live_rate']),
                                                 self._on_live_timer)

    # -- parameters ----------------------------------------------------------------------
    def _on_change(self, changed: set) -> None:
        self._options = layer_options(self.params.values)
        self._humans.options = live_options(self.params.values)
        self.get_logger().info(f'parameters changed: {sorted(changed)}')
        if self._layered is None:
            return                  # not configured: on_configure reads the parameters
        if changed & set(_SHAPING):
            self._layered = self._make_layered()
            self._sync_live()
            if self._active:
                self._rebuild()
        elif changed & set(_LIVE) and self._has_live_layer():
            self._on_live_timer()   # d_p or the staleness changed: redraw if the bodies did
        elif 'cloud_threshold' in changed and self._costmap is not None and self._active:
            self._publish(cloud_only=True)
            self._publish_stats()
        if 'live_rate' in changed:
            self._sync_live(rate_changed=True)

    # -- input ---------------------------------------------------------------------------
    def _reject(self, reason: str, detail: str) -> None:
        self._rejected[reason] += 1
        self.get_logger().warning(f'occupancy cloud rejected ({reason}): {detail}',
                                  throttle_duration_sec=float(self.params['log_throttle']))
        self._publish_stats()

    def _on_occupancy(self, msg: PointCloud2) -> None:
        self._counts['received'] += 1
        if msg.header.frame_id != self._grid.frame:
            self._reject('wrong_frame', f'frame {msg.header.frame_id!r}, grid frame is '
                         f'{self._grid.frame!r}')
            return
        try:
            H = cloud_to_occupancy(msg, self._grid)
        except GridError as exc:
            self._reject('not_on_grid', str(exc))
            return
        except (MessageError, HacollError) as exc:
            self._reject('malformed', str(exc))
            return
        if np.array_equal(H, self._H):
            self._counts['unchanged'] += 1
            self._publish_stats()
            return
        self._H = H
        if self._active:            # inactive: the latest H waits for on_activate
            self._rebuild()

    def _on_skeleton(self, msg: PointCloud2) -> None:
        """Take a ``human/skeleton`` frame into the live bodies; redraw them at most live_rate."""
        stats = self._skeletons
        stats['received'] += 1
        self._stats_dirty = True
        try:
            # the stamp's age by the node clock (ROS time; /clock with use_sim_time)
            bodies, stamp_ns = checked_skeleton_frame(
                msg, self._grid.frame, now_ns=self.get_clock().now().nanoseconds,
                max_age=float(self.params['max_skeleton_age']),
                max_future=float(self.params['max_future_stamp']))
            # an empty frame is heard too (the tracker sees nobody): bodies leave when stale
            self._humans.update(bodies, stamp_ns * 1e-9, time.monotonic())
        except SkeletonRejected as exc:
            code, reason = exc.code, str(exc)
        except HacollError as exc:
            code, reason = 'malformed', str(exc)
        else:
            stats['accepted'] += 1
            stats['bodies'] = len(self._humans)
            stats['bodies_seen'] = self._humans.counts['bodies']
            self._on_live_timer()   # drawn now unless the last live rebuild is too recent
            return
        stats['rejected'] += 1
        stats['rejected_by'][code] += 1
        stats['last_reason'] = f'skeleton refused ({code}): {reason}'
        self.get_logger().warning(stats['last_reason'] + ' (the live bodies are kept)',
                                  throttle_duration_sec=float(self.params['log_throttle']))

    def _prune(self) -> None:
        now = time.monotonic()
        dropped = self._humans.prune(now, hold_silent=True)     # silent: the last bodies stay
        if self._humans.tracking(now) != self._tracking_seen:
            self._tracking_seen = self._humans.tracking(now)
            self._stats_dirty = True
        if dropped:
            self._skeletons['dropped_stale'] += dropped
            self._skeletons['bodies'] = len(self._humans)
            self._stats_dirty = True

    def _bodies_key(self) -> tuple:
        """Return what the live layer draws, the inflated links (stale bodies dropped first)."""
        self._prune()
        caps = self._humans.capsules()
        return tuple(np.ascontiguousarray(v, dtype=float).tobytes()
                     for v in (caps.a, caps.b, caps.radius, caps.protective))

    def _on_live_timer(self) -> None:
        """
        Drop stale bodies; rebuild when the drawn bodies changed; publish changed counters.

        Runs on every accepted skeleton frame and on a timer of twice ``live_rate``; a rebuild
        for the live bodies comes at least 1 / ``live_rate`` s after the previous one (a
        change waits at most 1.5 / ``live_rate`` s for the timer); the skeleton counters go to
        ``~/stats`` at most ``live_rate`` times a second (with every map at once).
        """
        if self._layered is None:
            return
        key = self._bodies_key()        # drops the stale bodies, also while inactive
        period, now = 1.0 / float(self.params['live_rate']), time.monotonic()
        if self._active and now - self._live_built >= period and key != self._live_key:
            self._rebuild(new_h=False)
        elif self._stats_dirty and now - self._stats_at >= period:
            self._publish_stats()       # skeleton counters, at most live_rate times a second

    # -- output --------------------------------------------------------------------------
    def _rebuild(self, new_h: bool = True) -> None:
        """
        Update the layers that are not current, combine them and publish.

        ``new_h`` false: only the live bodies changed; the layers of H and of the scene are
        current and are not recomputed (only live_human and the combination are).
        """
        t0 = time.perf_counter()
        inputs: dict[str, Any] = {'H': self._H} if new_h else {}
        live = self._has_live_layer()
        if live:
            key = self._bodies_key()
            if key != self._live_key:
                inputs['live_humans'] = self._humans    # bumps the layer's input version
                self._live_key = key
        self._layered.update(**inputs)
        for name in self._layered.last_updated:
            self._layer_updates[name] = self._layer_updates.get(name, 0) + 1
        self._costmap = self._layered.cost_map()
        ms = round(1e3 * (time.perf_counter() - t0), 3)
        self._counts['builds'] += 1
        self._counts['last_build_ms'] = ms
        if 'live_humans' in inputs:
            self._live_built = time.monotonic()
            if not new_h:
                self._counts['live_builds'] += 1
                self._counts['last_live_build_ms'] = ms
        self._publish()
        self._publish_stats()

    def _publish(self, cloud_only: bool = False) -> None:
        stamp = self.get_clock().now().nanoseconds
        if not cloud_only:
            self._grid_pub.publish(costmap_to_grid_cloud(
                self._costmap, stamp, self._layered.label,
                history=(int(self._H.sum()), int(np.count_nonzero(self._H)))))
            self._counts['published'] += 1
            if self._costmap_pub is not None:
                self._costmap_pub.publish(costmap_to_cloud(self._costmap, stamp))
                self._counts['published_dense'] += 1
        self._cloud_pub.publish(costmap_threshold_cloud(
            self._costmap, self.params['cloud_threshold'], stamp))

    def stats(self) -> dict:
        """Counters as published on ``~/stats``."""
        layered = self._layered
        now = time.monotonic()
        since = self._humans.since_frame(now)
        skeletons = {**self._skeletons, 'rejected_by': dict(self._skeletons['rejected_by']),
                     'tracking': self._humans.tracking(now),
                     'since_frame_s': None if since is None else round(since, 3),
                     'silences': self._humans.counts['silences']}
        return {**self._counts, 'rejected': dict(self._rejected),
                'mode': layered.mode if layered else None,
                'layers': layered.label if layered else None,
                'layer_updates': dict(self._layer_updates),
                'live_layer': self._skeleton_sub is not None, 'skeletons': skeletons}

    def _publish_stats(self) -> None:
        self._stats_dirty = False
        self._stats_at = time.monotonic()
        self._stats_pub.publish(String(data=json.dumps(self.stats(), sort_keys=True)))


def main(args: list[str] | None = None) -> int:
    """Run the node until interrupted; returns the exit code."""
    return run_node(CostmapPublisherNode, NODE_NAME, args=args)


if __name__ == '__main__':
    raise SystemExit(main())
