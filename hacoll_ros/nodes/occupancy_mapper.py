"""
occupancy_mapper: accumulate the human occupancy map H (eq. 1) from canonical skeletons.

Subscribes
    ``human/skeleton`` (remap it; deprecated: ``input_topic``): a PointCloud2 in the layout
    of ``skeleton_ingest`` (fields x, y, z FLOAT32 m, body UINT32, joint UINT16 index into
    ``CANONICAL_JOINTS``). Best effort, keep last ``queue_depth`` (default 100: a burst waits
    in the queue instead of being overwritten). Every body of a message is one frame of
    eq. (1): the body model (``config/body_model.yaml``, ``hacoll_ros.core.human.body_model``)
    samples points on its 24 cylindrical links and each point increments its voxel (mode
    ``points``), or each voxel a link covers is incremented once per frame (mode
    ``voxels_once``). Messages whose
    frame differs from the grid frame, whose header stamp has ``nanosec >= 1e9`` and malformed
    messages are rejected and counted; an empty frame (nobody in view) adds nothing and is
    counted ``empty_frames``. Stamps are not judged by age: H is built from history.

    Lost messages: the callback takes rclpy's message info; gaps in its
    ``publication_sequence_number`` count the messages published but never received (lost on
    the wire or overwritten in the queue) as ``lost`` while exactly one publisher is matched,
    else the message counts in ``loss_untracked`` (:mod:`hacoll_ros.ros.loss`). A publisher's
    messages before the first one received (its first sequence number - 1: sent before this
    node subscribed, or lost) are ``lost_before_first``. Losses are logged with a throttled
    warning.

    Batching: the callback only decodes and checks a message and queues its bodies; the
    queued frames go into H in one vectorized update (about 20x cheaper per frame than one
    update per message, same counts) at every publish tick, when ``max_batch_frames`` are
    queued, and before a reset, a save or a mode change takes effect. ``frames`` and the point
    counters of ``~/stats`` count frames once they are in H.

Publishes
    ``human/occupancy`` (remap it; deprecated: ``output_topic``): ``sensor_msgs/PointCloud2``,
    sparse: one
    point per voxel with H > 0 at the voxel centre, fields ``x, y, z`` (FLOAT32, m) and
    ``count`` (UINT32; H is int64 in the node and in MAP.npz, a count above 2^32 - 1 is sent
    as 2^32 - 1 and counted in ``saturated_voxels``); ``header.frame_id`` = grid frame.
    LATCHED_QOS (reliable, transient local, depth 1). Sent once at start and then at
    ``publish_rate`` Hz whenever H changed. The grid geometry is not in the message: every
    node reads it from the scene file (parameter ``scene_file``).

    ``~/stats``: ``std_msgs/String`` JSON counters, LATCHED_QOS: ``messages``, ``frames``
    (bodies added), ``points_added``, ``points_dropped`` (outside the grid), ``rejected``
    (messages by reason: ``wrong_frame``, ``invalid_stamp``, ``malformed``), ``empty_frames``,
    ``published``, ``total`` (sum of H), ``max_count``, ``saturated_voxels`` (voxels whose
    count the last published cloud clipped to the UINT32 maximum; logged once per
    publication that clips), ``saturated_increments`` (increments not made because a voxel
    held 2^63 - 1), ``lost``, ``lost_before_first`` and ``loss_untracked`` (above), and
    ``joints`` (where the skeleton joints of the added frames fell,
    :class:`hacoll_ros.core.human.occupancy.JointCoverage`: ``inside``, ``outside``,
    ``outside_share``, ``extent`` of the joints and ``grid``, metres). When more than half of
    a batch's joints lie outside the grid (a camera extrinsic that puts the person elsewhere:
    H stays nearly empty) a throttled warning names the share and the extents, and
    ``/diagnostics`` WARNs for the report.

    ``/diagnostics``: ``diagnostic_msgs/DiagnosticArray``, every ``diagnostics_period`` s, one
    status (OK / WARN / ERROR with the reasons, these counters as key-values, WARN after
    ``diagnostics_stale_after`` s without input while a publisher is matched); the level rules
    are :data:`hacoll_ros.ros.diagnostics.OCCUPANCY_MAPPER_RULES`.

Services
    ``~/reset`` (std_srvs/Trigger): clear H (and publish the empty map).
    ``~/save`` (std_srvs/Trigger): write MAP.npz (``hacoll_ros.io.maps.save_map``) to the
    parameter ``save_path``; the response message holds the absolute path or the error.

Parameter ``initial_map``: a MAP.npz loaded at start. A map whose grid geometry (frame, origin,
resolution, shape) differs from the scene's grid is refused: the node logs the difference and
exits with status 1 instead of silently starting empty or on the wrong grid. A file that is not
a valid MAP.npz (missing, truncated, not a zip, wrong keys, dtypes or shapes) is refused the
same way, with one line naming the file and the problem (``hacoll_ros.io.maps.load_map``).
"""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger

from hacoll_ros.core.human.body_model import BodyModel, default_body_model_path
from hacoll_ros.core.errors import ConfigError, GridError, HacollError
from hacoll_ros.core.human.occupancy import OccupancyMap, OFF_GRID_WARN_SHARE
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.io.maps import load_map, save_map
from hacoll_ros.ros import names
from hacoll_ros.ros.conversions import cloud_to_skeletons, occupancy_to_cloud
from hacoll_ros.ros.diagnostics import NodeDiagnostics, OCCUPANCY_MAPPER_RULES
from hacoll_ros.ros.loss import before_first_warning, loss_warning, SequenceGapCounter
from hacoll_ros.ros.node_main import run_node
from hacoll_ros.ros.params import non_empty, one_of, ParameterTable, ParamSpec, positive
from hacoll_ros.ros.qos import LATCHED_QOS, SENSOR_QOS

NODE_NAME = 'occupancy_mapper'
MODES = ('points', 'voxels_once')
#: Largest value of the UINT32 ``count`` field of human/occupancy.
WIRE_COUNT_MAX = int(np.iinfo(np.uint32).max)

PARAMS = (
    ParamSpec('scene_file', '', "scene YAML giving the grid; '' = bundled config/scene.yaml",
              read_only=True),
    ParamSpec('body_model_file', '', "body model YAML; '' = bundled config/body_model.yaml (the "
              'built-in model if that file is absent)', read_only=True),
    ParamSpec('mode', 'points', 'points: every sample point increments its voxel (eq. 1); '
              'voxels_once: each voxel a link covers counts once per frame',
              check=one_of(*MODES), constraints=' | '.join(MODES)),
    ParamSpec('input_topic', '', names.deprecated_topic_description(names.SKELETON),
              read_only=True),
    ParamSpec('queue_depth', 100, 'subscription queue depth (keep last, best effort) of the '
              'skeleton input, messages', check=lambda v: None if v >= 1 else 'must be >= 1',
              constraints='>= 1', read_only=True),
    ParamSpec('max_batch_frames', 256, 'queued skeleton frames that trigger an update of H '
              'before the next publish tick, frames',
              check=lambda v: None if v >= 1 else 'must be >= 1', constraints='>= 1'),
    ParamSpec('output_topic', '', names.deprecated_topic_description(names.OCCUPANCY),
              read_only=True),
    ParamSpec('publish_rate', 2.0, 'rate of human/occupancy updates when H changed, Hz',
              check=positive, constraints='> 0'),
    ParamSpec('save_path', 'MAP.npz', 'file ~/save writes (relative to the working directory)',
              check=non_empty),
    ParamSpec('initial_map', '', "MAP.npz loaded at start (must match the scene grid); '' = "
              'start empty', read_only=True),
    ParamSpec('log_throttle', 5.0, 'at most one rejection warning per this many seconds',
              check=positive),
)


class OccupancyMapperNode(Node):
    """Accumulate H from skeletons; publish it, reset it and save it on request."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self.params = ParameterTable(self, PARAMS, on_change=self._on_change)
        self._scene = Scene.load(self.params['scene_file'] or None)
        self._grid = self._scene.grid
        self._body = self._load_body_model(self.params['body_model_file'])
        self._map = self._initial_map(self.params['initial_map'])
        self._counts = {'messages': 0, 'frames': 0, 'points_added': 0, 'points_dropped': 0,
                        'published': 0, 'empty_frames': 0}
        self._rejected = {'wrong_frame': 0, 'invalid_stamp': 0, 'malformed': 0}
        self._saturated_voxels = 0
        self._changed = True
        self._stats_changed = True
        self._gaps = SequenceGapCounter()
        self._pending: list[np.ndarray] = []   # (32, 3) frames not yet in H
        self._pending_mode = self.params['mode']

        self._pub = self.create_publisher(PointCloud2, names.deprecated_topic_parameter(
            self, self.params, 'output_topic', names.OCCUPANCY), LATCHED_QOS)
        self._stats_pub = self.create_publisher(String, '~/stats', LATCHED_QOS)
        qos = copy.copy(SENSOR_QOS)
        qos.depth = int(self.params['queue_depth'])
        self._sub = self.create_subscription(PointCloud2, names.deprecated_topic_parameter(
            self, self.params, 'input_topic', names.SKELETON), self._on_skeleton, qos)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.create_service(Trigger, '~/save', self._on_save)
        self._timer = self.create_timer(1.0 / self.params['publish_rate'], self._tick)
        self._tick()
        self._diagnostics = NodeDiagnostics(
            self, self.params, 'occupancy map', self._diagnostic_counters,
            OCCUPANCY_MAPPER_RULES, input_counter='messages',
            ok_message=lambda c: f'{c["frames"]} frames in the map, total {c["total"]}')
        self.get_logger().info(
            f'mapping {self._sub.topic_name} ({self.params["mode"]}) onto grid '
            f'{self._grid.shape} @ {self._grid.resolution} m in {self._grid.frame!r}; '
            f'{self._body.num_links} links')

    def _load_body_model(self, path: str) -> BodyModel:
        if path or default_body_model_path().is_file():
            return BodyModel.load(path or None)
        self.get_logger().warning(f'{default_body_model_path()} not found: using the built-in '
                                  'body model')
        return BodyModel.default()

    def _initial_map(self, path: str) -> OccupancyMap:
        if not path:
            return OccupancyMap(self._grid)
        try:
            loaded = load_map(os.path.expanduser(path))
        except ConfigError as exc:
            raise ConfigError(f'initial_map: {exc}') from None
        if not loaded.grid.same_geometry(self._grid):
            raise GridError(f'initial_map {path} has grid {loaded.grid}, the scene grid is '
                            f'{self._grid}; refusing to start')
        self.get_logger().info(f'loaded initial map {path}: total {loaded.total}')
        return loaded

    def _on_change(self, changed: set) -> None:
        if 'mode' in changed:
            self._flush()  # frames received before the change count in the old mode
        if 'publish_rate' in changed:
            self._timer.cancel()
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(1.0 / self.params['publish_rate'], self._tick)
        self.get_logger().info(f'parameters changed: {sorted(changed)}')

    # -- input ---------------------------------------------------------------------------
    def _reject(self, reason: str, detail: str) -> None:
        self._rejected[reason] += 1
        self.get_logger().warning(f'skeleton message rejected ({reason}): {detail}',
                                  throttle_duration_sec=float(self.params['log_throttle']))

    def _on_skeleton(self, msg: PointCloud2, info: Mapping[str, Any] | None) -> None:
        self._counts['messages'] += 1
        self._stats_changed = True
        gap, seq = self._gaps.update_from_info(info, self._sub.get_publisher_count())
        throttle = float(self.params['log_throttle'])
        if gap:
            self.get_logger().warning(loss_warning(gap, seq, self._sub.topic_name,
                                                   self._gaps.lost),
                                      throttle_duration_sec=throttle)
        if self._gaps.last_before_first:
            self.get_logger().warning(
                before_first_warning(self._gaps.last_before_first, seq, self._sub.topic_name,
                                     self._gaps.lost_before_first),
                throttle_duration_sec=throttle)
        if msg.header.stamp.nanosec >= 1_000_000_000:
            self._reject('invalid_stamp', f'header stamp nanosec {msg.header.stamp.nanosec} is '
                         'not below 1e9')
            return
        if msg.header.frame_id != self._grid.frame:
            self._reject('wrong_frame', f'frame {msg.header.frame_id!r}, grid frame is '
                         f'{self._grid.frame!r}')
            return
        try:
            bodies = cloud_to_skeletons(msg)
        except HacollError as exc:
            self._reject('malformed', str(exc))
            return
        if not bodies:          # nobody in view (a live tracker says so): nothing to add
            self._counts['empty_frames'] += 1
            return
        if not self._pending:
            self._pending_mode = self.params['mode']
        self._pending.extend(bodies.values())
        if len(self._pending) >= self.params['max_batch_frames']:
            self._flush()

    def _flush(self) -> None:
        """Add the queued frames to H in one vectorized update (in the mode they came in)."""
        if not self._pending:
            return
        frames = np.stack(self._pending)
        self._pending = []
        outside_before, total_before = self._map.joints.outside, self._map.joints.total
        try:
            added, dropped = self._map.add_skeletons(frames, self._body, self._pending_mode)
        except HacollError as exc:  # cannot happen for decoded clouds; never lose it silently
            self._rejected['malformed'] += frames.shape[0]
            self.get_logger().error(f'{frames.shape[0]} skeleton frame(s) could not be added: '
                                    f'{exc}')
            return
        joints = self._map.joints
        batch_out, batch_all = joints.outside - outside_before, joints.total - total_before
        if batch_all and batch_out / batch_all > OFF_GRID_WARN_SHARE:
            self.get_logger().warning(
                f'{batch_out} of {batch_all} skeleton joints of the last {frames.shape[0]} '
                f'frame(s) are outside the grid; in total {joints.message()}',
                throttle_duration_sec=float(self.params['log_throttle']))
        self._counts['frames'] += frames.shape[0]
        self._counts['points_added'] += int(added)
        self._counts['points_dropped'] += int(dropped)
        self._stats_changed = True
        if added:
            self._changed = True

    # -- output --------------------------------------------------------------------------
    def _publish_map(self) -> None:
        counts = self._map.counts
        if self._map.max_count > WIRE_COUNT_MAX:   # the UINT32 field cannot hold it: clip
            over = counts > WIRE_COUNT_MAX
            self._saturated_voxels = int(np.count_nonzero(over))
            counts = np.where(over, WIRE_COUNT_MAX, counts)
            self.get_logger().warning(
                f'{self._saturated_voxels} voxel count(s) exceed the UINT32 count field of '
                f'{self._pub.topic_name}: published as {WIRE_COUNT_MAX} (H keeps the exact '
                'counts; ~/save writes them)',
                throttle_duration_sec=float(self.params['log_throttle']))
        else:
            self._saturated_voxels = 0
        self._pub.publish(occupancy_to_cloud(counts, self._grid,
                                             self.get_clock().now().nanoseconds))
        self._counts['published'] += 1
        self._changed = False
        self._stats_changed = True

    def _tick(self) -> None:
        self._flush()
        if self._changed:
            self._publish_map()
        if self._stats_changed:
            self._stats_changed = False
            self._stats_pub.publish(String(data=json.dumps(self.stats(), sort_keys=True)))

    def stats(self) -> dict:
        """Counters as published on ``~/stats``."""
        return {**self._counts, **self._gaps.stats(), 'rejected': dict(self._rejected),
                'total': self._map.total, 'max_count': self._map.max_count,
                'saturated_voxels': self._saturated_voxels,
                'saturated_increments': self._map.saturated_increments,
                'joints': self._map.joints.stats()}

    def _diagnostic_counters(self) -> dict:
        """Counters of the /diagnostics status: ``~/stats`` plus the input's publishers."""
        return {**self.stats(), 'input_publishers': self._sub.get_publisher_count()}

    # -- services ------------------------------------------------------------------------
    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        self._flush()
        self._map.reset()
        self._publish_map()
        self._tick()
        response.success = True
        response.message = 'occupancy map cleared'
        self.get_logger().info(response.message)
        return response

    def _on_save(self, request: Trigger.Request, response: Trigger.Response
                 ) -> Trigger.Response:
        self._flush()
        path = Path(os.path.expanduser(self.params['save_path'])).resolve()
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            save_map(path, self._map, mode=self.params['mode'])
        except (HacollError, OSError) as exc:
            response.success = False
            response.message = f'cannot save {path}: {exc}'
            self.get_logger().error(response.message)
            return response
        response.success = True
        response.message = str(path)
        self.get_logger().info(f'saved occupancy map to {path}')
        return response


def main(args: list[str] | None = None) -> int:
    """Run the node until interrupted; returns the exit code."""
    return run_node(OccupancyMapperNode, NODE_NAME, args=args)


if __name__ == '__main__':
    raise SystemExit(main())
