"""
skeleton_ingest: tracker skeletons -> canonical skeletons in the workspace frame.

Subscribes
    ``body_tracking_data`` (parameter ``marker_topic``; ``''`` = off; kept beside remapping
    because it switches the input off):
    ``visualization_msgs/MarkerArray`` in the Azure Kinect driver layout (all bodies in one
    message, marker id = body_id * 100 + joint index in ``marker_profile`` order, DELETE and
    DELETEALL markers ignored). Best effort, keep last ``queue_depth`` (a burst waits in the
    queue instead of being overwritten). With ``raw_markers`` (default) the node takes the
    serialized message and reads it with :mod:`hacoll_ros.io.marker_cdr` (about 0.08 ms for a
    32-marker array instead of rclpy's 1.6 ms deserialization); ``raw_markers: false`` uses
    rclpy's message and :func:`~hacoll_ros.io.skeleton_decode.bodies_from_marker_array` (same
    result).

    parameter ``pose_topic`` (``''`` = off): ``geometry_msgs/PoseArray``, one body (id 0) with
    one pose per joint of ``pose_profile`` in profile order. Best effort, keep last
    ``queue_depth`` like the marker input.

Publishes
    ``human/skeleton`` (remap it; the deprecated ``output_topic`` still works):
    ``sensor_msgs/PointCloud2``, one message per input message holding every accepted body;
    ``header.frame_id`` = workspace frame (the scene's ``frame``, default ``world``),
    ``header.stamp`` = source stamp; fields ``x, y, z``
    (FLOAT32, metres), ``body`` (UINT32, source body id), ``joint`` (UINT16, index into
    ``hacoll_ros.core.human.skeleton.CANONICAL_JOINTS``, the 32 K4ABT joints); only the joints the
    source provides. Little endian, packed (point_step 18), height 1. SENSOR_QOS (best effort).
    An input message without any body (nobody in view) gives an empty frame (stamped with the
    PoseArray's stamp, or the node clock for an empty MarkerArray, which has no header;
    ``published_empty``): a live tracker that sees nobody is not a silent one. Nothing is
    published for a message whose bodies were all rejected (something was seen, not trusted).

    ``~/stats``: ``std_msgs/String`` holding JSON counters, LATCHED_QOS, sent every
    ``stats_period`` s when they changed: ``messages`` (received), ``empty_messages``,
    ``malformed`` (messages that could not be decoded, including a header stamp with
    ``nanosec >= 1e9``), ``accepted`` (bodies), ``rejected`` (bodies by reason:
    ``non_finite``, ``missing_joints``, ``bone_length``, ``wrong_frame``, ``outside_grid``,
    ``empty``, ``no_links``, ``no_confidence``), ``joints_dropped`` (single joints dropped
    from bodies by reason: ``non_finite``, ``low_confidence``, ``short_bone``, ``speed``),
    ``track_resets`` (a body's stamps went backwards), ``tracks_expired`` (body ids forgotten
    after ``track_timeout``), ``decode`` (what the decoders dropped, by reason:
    :data:`hacoll_ros.io.skeleton_decode.DECODE_COUNTERS` - ``ignored_markers``,
    ``joint_index_out_of_range``, ``duplicate_markers``, ``duplicate_bodies`` (a body with a
    marker id given twice is dropped whole), ``extra_poses``, ``invalid_stamp``),
    ``published`` (messages), ``published_empty`` (empty frames), ``lost``,
    ``lost_before_first`` and ``loss_untracked`` (below, summed over both inputs;
    ``loss_by_input`` has them per input, ``markers`` and ``poses``); ``frames_seen`` (bodies
    per ``frame_id``), ``wrong_frames`` (bodies rejected ``wrong_frame`` per ``frame_id``)
    against ``expected_frames`` (the camera frames, then the workspace frame),
    ``outside_limit_after_transform`` (bodies within ``max_abs_coordinate`` in camera
    coordinates but beyond it in the workspace; counted in ``non_finite``).

    ``/diagnostics``: ``diagnostic_msgs/DiagnosticArray``, every ``diagnostics_period`` s, one
    status (OK / WARN / ERROR with the reasons, these counters as key-values, WARN after
    ``diagnostics_stale_after`` s without input while a publisher is matched); the level rules
    are :data:`hacoll_ros.ros.diagnostics.SKELETON_INGEST_RULES`.

Lost messages (both inputs): each subscription callback takes rclpy's message info; gaps in
its ``publication_sequence_number`` count the messages published but never received - lost on
the wire or overwritten in the subscription queue - as ``lost`` while exactly one publisher is
matched, else the message counts in ``loss_untracked`` (:mod:`hacoll_ros.ros.loss` has the
details). A publisher's messages before the first one received (its first sequence number - 1)
are ``lost_before_first``: sent before this node subscribed (normal for a live sensor started
first) or lost. Losses are logged with a throttled warning.

Processing (``hacoll_ros.core.human.skeleton.SkeletonIngestor``): a body whose ``frame_id`` is
``camera_frame`` is transformed by the static camera -> workspace extrinsic (``camera_xyz`` and
``camera_rpy``, or ``camera_quat`` when set; defaults from the scene file's first camera); a
body whose ``frame_id`` is one of ``extra_cameras`` (default: the scene's other ``cameras:``)
by that camera's extrinsic; a body already in the workspace frame passes untransformed; any
other frame is rejected ``wrong_frame`` and the warning names the frame seen and the frames
expected. ``max_abs_coordinate`` is checked before and after the transform. A scene file
with an unknown key or a bad value stops the node at start (exit code 1, the file and key path
in the error). Bodies with
inf or huge coordinates, required joints absent from the message, a too long bone, or no
body-model link left are rejected and counted, with a throttled warning; the good bodies of
the same message still flow. Single bad joints only drop themselves (and the body-model links
that need them), counted in ``joints_dropped``: a joint with a NaN coordinate (how a
PoseArray marks one joint missing), a confidence below ``min_confidence`` (profiles that
declare one, e.g. ``config/skeleton_profiles/kinect_v2_tracking_state.yaml``; such a
``marker_profile`` makes the node read MarkerArrays with rclpy, as the CDR reader has no
``color.a``), the distal joint of a bone shorter than ``min_bone_length`` (a 2 mm finger
bone), and a joint faster than ``max_joint_speed`` since its last accepted position in the
same body id (the first frame of a body id is taken as it is; see
``hacoll_ros.core.human.skeleton.JointTracks``).

Parameters: see :data:`STATIC_PARAMS` and :func:`scene_params` (``ros2 param describe``).
"""

from __future__ import annotations

import copy
import dataclasses
import json
from typing import Any, Mapping

import numpy as np
from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from hacoll_ros.core.errors import ConfigError, HacollError
from hacoll_ros.core.maps.scene import CameraExtrinsic, Scene
from hacoll_ros.core.human.skeleton import (CORE_JOINTS, get_profile, IngestedSkeleton,
                                            IngestStats, JOINT_INDEX, RejectReason,
                                            SkeletonCheckOptions, SkeletonIngestor)
from hacoll_ros.io.marker_cdr import bodies_from_marker_array_cdr
from hacoll_ros.io.skeleton_decode import bodies_from_marker_array, bodies_from_pose_array
from hacoll_ros.ros import names
from hacoll_ros.ros.conversions import skeletons_to_cloud
from hacoll_ros.ros.diagnostics import NodeDiagnostics, SKELETON_INGEST_RULES
from hacoll_ros.ros.loss import before_first_warning, loss_warning, SequenceGapCounter
from hacoll_ros.ros.node_main import run_node
from hacoll_ros.ros.params import (finite_vector, non_negative, ParameterTable, ParamSpec,
                                   positive)
from hacoll_ros.ros.qos import LATCHED_QOS, SENSOR_QOS

NODE_NAME = 'skeleton_ingest'


def _profile_check(value: Any) -> str | None:
    try:
        get_profile(value)
    except ConfigError as exc:
        return str(exc)
    return None


def _joints_check(value: Any) -> str | None:
    bad = [j for j in value if str(j).lower() not in JOINT_INDEX]
    return f'unknown canonical joints {bad}' if bad else None


def _quat_check(value: Any) -> str | None:
    reason = finite_vector(0, 4)(value)
    if reason is None and value and float(np.linalg.norm(value)) < 1e-6:
        reason = 'quaternion must be non-zero'
    return reason


STATIC_PARAMS = (
    ParamSpec('scene_file', '', "scene YAML giving frame, grid and camera; '' = bundled "
              'config/scene.yaml', read_only=True),
    ParamSpec('marker_topic', names.BODY_TRACKING, "Azure-Kinect-style MarkerArray topic; "
              "'' = no MarkerArray input (kept beside remapping: '' switches the input off)",
              read_only=True),
    ParamSpec('queue_depth', 100, 'subscription queue depth (keep last) of the MarkerArray and '
              'PoseArray inputs, messages', check=lambda v: None if v >= 1 else 'must be >= 1',
              constraints='>= 1', read_only=True),
    ParamSpec('raw_markers', True, 'read MarkerArrays from their serialized bytes with the '
              'fast CDR reader (false: rclpy deserialization)', read_only=True),
    ParamSpec('marker_profile', 'azure_kinect', 'joint profile of the markers (marker id % 100 '
              'indexes it): azure_kinect, kinect_v2, openni or a profile YAML path',
              check=_profile_check, read_only=True),
    ParamSpec('pose_topic', '', "PoseArray topic (one body, one pose per joint); '' = off "
              '(kept beside remapping: an optional input with no fixed name)', read_only=True),
    ParamSpec('pose_profile', 'azure_kinect', 'joint profile of the PoseArray poses',
              check=_profile_check, read_only=True),
    ParamSpec('output_topic', '', names.deprecated_topic_description(names.SKELETON),
              read_only=True),
    ParamSpec('required_joints', list(CORE_JOINTS), 'canonical joints a body must provide',
              check=_joints_check),
    ParamSpec('min_bone_length', 0.01, 'shortest plausible bone, m', check=non_negative,
              constraints='>= 0 and < max_bone_length'),
    ParamSpec('max_bone_length', 0.8, 'longest plausible bone, m', check=positive,
              constraints='> min_bone_length'),
    ParamSpec('max_abs_coordinate', 100.0, 'largest plausible |coordinate| of a joint, m',
              check=positive),
    ParamSpec('min_confidence', 0.5, 'joints whose confidence (profiles that declare one) is '
              'below this are dropped; 0.5 keeps Kinect v2 inferred joints, 1.0 drops them',
              check=lambda v: None if 0.0 <= v <= 1.0 else 'must be in [0, 1]',
              constraints='0 <= value <= 1'),
    ParamSpec('max_joint_speed', 5.0, 'fastest plausible joint speed, m/s: a joint that moved '
              'faster since its last accepted position in the same body id is dropped; 0 = off',
              check=non_negative),
    ParamSpec('track_timeout', 1.0, 'a body id not seen for this long (message stamps) is '
              'forgotten; its next frame starts a new speed track, s', check=positive),
    ParamSpec('reject_outside_grid', False, 'reject bodies with no joint inside the grid'),
    ParamSpec('log_throttle', 5.0, 'at most one rejection warning per this many seconds',
              check=positive),
    ParamSpec('stats_period', 1.0, 'period of the ~/stats counters, s', check=positive,
              read_only=True),
)


def _fmt(x: float) -> str:
    return repr(float(x))


def camera_spec(cam: CameraExtrinsic) -> str:
    """``extra_cameras`` entry of a camera: ``'frame_id x y z qx qy qz qw'`` (m, quaternion)."""
    from scipy.spatial.transform import Rotation
    q = Rotation.from_matrix(cam.camera_to_world[:3, :3]).as_quat()
    return ' '.join([cam.frame_id] + [_fmt(v) for v in cam.xyz] + [_fmt(v) for v in q])


def parse_camera_spec(spec: str) -> CameraExtrinsic:
    """
    Parse an ``extra_cameras`` entry (ConfigError).

    ``'frame_id x y z qx qy qz qw'`` (translation in metres, quaternion) or ``'frame_id x y z
    roll pitch yaw'`` (fixed-axis, radians), whitespace separated.
    """
    parts = str(spec).split()
    if len(parts) not in (7, 8):
        raise ConfigError(f'extra_cameras entry {spec!r}: want "frame_id x y z qx qy qz qw" '
                          'or "frame_id x y z roll pitch yaw"')
    try:
        nums = [float(v) for v in parts[1:]]
    except ValueError:
        raise ConfigError(f'extra_cameras entry {spec!r}: not numbers') from None
    if len(nums) == 7:
        return CameraExtrinsic.from_pose(parts[0], nums[:3], quat=nums[3:])
    return CameraExtrinsic.from_pose(parts[0], nums[:3], rpy=nums[3:])


def _cameras_check(value: Any) -> str | None:
    try:
        frames = [parse_camera_spec(v).frame_id for v in value]
    except ConfigError as exc:
        return str(exc)
    dup = sorted({f for f in frames if frames.count(f) > 1})
    return f'frame ids given twice: {dup}' if dup else None


def scene_params(scene: Scene) -> tuple[ParamSpec, ...]:
    """
    Camera parameters whose defaults come from the scene file's cameras.

    ``camera_frame``, ``camera_xyz``, ``camera_rpy`` / ``camera_quat`` describe the scene's
    first (usually only) camera and override it; ``extra_cameras`` holds the others.
    """
    first = scene.cameras[0]
    rpy = list(first.rpy) if first.rpy is not None else [0.0, 0.0, 0.0]
    if first.quat is not None:
        quat = list(first.quat)
    elif first.rpy is None:   # built from a matrix: give its quaternion
        quat = [float(v) for v in camera_spec(first).split()[4:]]
    else:
        quat = []
    return (
        ParamSpec('camera_frame', first.frame_id,
                  'frame_id of the tracker messages (the first camera of the scene)',
                  check=lambda v: None if str(v).strip() else 'must not be empty'),
        ParamSpec('camera_xyz', [float(v) for v in first.xyz],
                  'camera origin in the workspace frame, m', check=finite_vector(3)),
        ParamSpec('camera_rpy', rpy or [0.0, 0.0, 0.0], 'camera orientation in the workspace '
                  'frame: fixed-axis roll, pitch, yaw, rad (used when camera_quat is empty)',
                  check=finite_vector(3)),
        ParamSpec('camera_quat', quat, 'camera orientation as quaternion x, y, z, w; empty = '
                  'use camera_rpy', check=_quat_check, array_type='double_array'),
        ParamSpec('extra_cameras', [camera_spec(c) for c in scene.cameras[1:]],
                  'further sensors, one "frame_id x y z qx qy qz qw" (or "frame_id x y z roll '
                  'pitch yaw") each, workspace frame, m / rad; default the scene\'s other '
                  'cameras', check=_cameras_check, array_type='string_array'),
    )


def build_ingestor(values: Mapping[str, Any], scene: Scene,
                   profile: str = 'marker_profile') -> SkeletonIngestor:
    """
    Build the ingestor the parameter ``values`` describe for one input (ConfigError).

    ``profile`` names the parameter holding the input's joint profile (``marker_profile`` or
    ``pose_profile``).
    """
    check = SkeletonCheckOptions(**{
        f.name: tuple(values[f.name]) if isinstance(values[f.name], list) else values[f.name]
        for f in dataclasses.fields(SkeletonCheckOptions) if f.init and f.name in values})
    if values['camera_quat']:
        first = CameraExtrinsic.from_pose(values['camera_frame'], values['camera_xyz'],
                                          quat=values['camera_quat'])
    else:
        first = CameraExtrinsic.from_pose(values['camera_frame'], values['camera_xyz'],
                                          rpy=values['camera_rpy'])
    cameras = [first] + [parse_camera_spec(v) for v in values.get('extra_cameras') or ()]
    return SkeletonIngestor(get_profile(values[profile]), world_frame=scene.frame,
                            check=check, cameras=cameras,
                            grid=scene.grid if values['reject_outside_grid'] else None)


class SkeletonIngestNode(Node):
    """Decode tracker messages, transform, check and publish canonical skeletons."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self._scene: Scene | None = None
        self.params = ParameterTable(self, STATIC_PARAMS, cross_check=self._cross_check,
                                     on_change=self._on_change)
        self._scene = Scene.load(self.params['scene_file'] or None)
        self.params.declare(scene_params(self._scene))
        self._ingestors = self._build_ingestors(IngestStats())
        self._counts = {'messages': 0, 'malformed': 0, 'published': 0, 'published_empty': 0}
        self._decode: dict[str, int] = {}
        self._gaps = {'markers': SequenceGapCounter(), 'poses': SequenceGapCounter()}
        self._stats_dirty = True

        self._pub = self.create_publisher(PointCloud2, names.deprecated_topic_parameter(
            self, self.params, 'output_topic', names.SKELETON), SENSOR_QOS)
        self._stats_pub = self.create_publisher(String, '~/stats', LATCHED_QOS)
        self._subs = []
        qos = copy.copy(SENSOR_QOS)
        qos.depth = int(self.params['queue_depth'])
        if self.params['marker_topic']:
            raw = bool(self.params['raw_markers'])
            if raw and self._ingestors['marker_profile'].profile.has_confidence:
                raw = False     # the CDR reader has no color.a: decode the whole message
                self.get_logger().info('marker_profile declares a confidence: reading '
                                       'MarkerArrays with rclpy (raw_markers ignored)')
            self._marker_sub = self.create_subscription(
                MarkerArray, self.params['marker_topic'],
                self._on_raw_markers if raw else self._on_markers, qos, raw=raw)
            self._subs.append(self._marker_sub)
        if self.params['pose_topic']:
            self._pose_sub = self.create_subscription(
                PoseArray, self.params['pose_topic'], self._on_poses, qos)
            self._subs.append(self._pose_sub)
        if not self._subs:
            self.get_logger().warning('no input: marker_topic and pose_topic are both empty')
        self._diagnostics = NodeDiagnostics(
            self, self.params, 'skeleton ingest', self._diagnostic_counters,
            SKELETON_INGEST_RULES, input_counter='messages',
            ok_message=lambda c: f'{c["accepted"]} bodies accepted, {c["published"]} '
                                 'messages published')
        # the start-up line before the first ~/stats: a reader that saw the stats and stops
        # the node at once finds it in the log
        self.get_logger().info(
            f'ingesting {self.params["marker_topic"] or "-"} (markers, '
            f'{self.params["marker_profile"]}) and {self.params["pose_topic"] or "-"} (poses, '
            f'{self.params["pose_profile"]}) from frame {self.params["camera_frame"]!r} into '
            f'{self._scene.frame!r} on {self._pub.topic_name}')
        self.create_timer(self.params['stats_period'], self._publish_stats)
        self._publish_stats()

    # -- parameters ----------------------------------------------------------------------
    def _cross_check(self, values: Mapping[str, Any]) -> str | None:
        if self._scene is None or 'camera_xyz' not in values:
            return None
        try:
            build_ingestor(values, self._scene)
        except HacollError as exc:
            return str(exc)
        return None

    def _build_ingestors(self, stats: IngestStats) -> dict[str, SkeletonIngestor]:
        out = {}
        for key in ('marker_profile', 'pose_profile'):
            out[key] = build_ingestor(self.params.values, self._scene, key)
            out[key].stats = stats  # one set of counters for both inputs
        return out

    def _on_change(self, changed: set) -> None:
        self._ingestors = self._build_ingestors(self._ingestors['marker_profile'].stats)
        self.get_logger().info(f'parameters changed: {sorted(changed)}')

    # -- input ---------------------------------------------------------------------------
    def _on_raw_markers(self, data: bytes, info: Mapping[str, Any]) -> None:
        self._count_lost('markers', self._marker_sub, info)
        self._handle(data, bodies_from_marker_array_cdr, self._ingestors['marker_profile'])

    def _on_markers(self, msg, info: Mapping[str, Any]) -> None:
        self._count_lost('markers', self._marker_sub, info)
        self._handle(msg, bodies_from_marker_array, self._ingestors['marker_profile'])

    def _count_lost(self, which: str, sub, info: Mapping[str, Any]) -> None:
        gaps = self._gaps[which]
        gap, seq = gaps.update_from_info(info, sub.get_publisher_count())
        throttle = float(self.params['log_throttle'])
        if gap:
            self.get_logger().warning(loss_warning(gap, seq, sub.topic_name, gaps.lost),
                                      throttle_duration_sec=throttle)
        if gaps.last_before_first:
            self.get_logger().warning(
                before_first_warning(gaps.last_before_first, seq, sub.topic_name,
                                     gaps.lost_before_first),
                throttle_duration_sec=throttle)

    def _on_poses(self, msg, info: Mapping[str, Any]) -> None:
        self._count_lost('poses', self._pose_sub, info)
        self._handle(msg, bodies_from_pose_array, self._ingestors['pose_profile'])

    def _handle(self, msg, decode, ingestor: SkeletonIngestor) -> None:
        self._counts['messages'] += 1
        self._stats_dirty = True
        throttle = float(self.params['log_throttle'])
        before = dict(self._decode)
        try:
            bodies = decode(msg, ingestor.profile, self._decode)
        except HacollError as exc:
            self._counts['malformed'] += 1
            self.get_logger().warning(f'malformed message dropped: {exc}',
                                      throttle_duration_sec=throttle)
            return
        dropped = {k: v - before.get(k, 0) for k, v in self._decode.items()
                   if v != before.get(k, 0)}
        if dropped:
            self.get_logger().warning(
                f'decoding dropped {dropped} (profile {ingestor.profile.name!r}; a body with '
                'a marker id given twice is dropped whole)', throttle_duration_sec=throttle)
        if not bodies and dropped.get('duplicate_bodies'):
            return  # not empty: every body had duplicate markers (counted in decode)
        if not bodies:
            ingestor.ingest(bodies)
            # nobody in view: an empty frame says so to the live readers (no frame at all
            # would be a silent tracker: unknown). An empty MarkerArray has no header (the
            # Azure Kinect driver sends one per frame then): stamped with the node clock.
            header = getattr(msg, 'header', None)
            stamp = header.stamp if header is not None else self.get_clock().now().to_msg()
            self._pub.publish(skeletons_to_cloud({}, self._scene.frame, stamp))
            self._counts['published_empty'] += 1
            return
        accepted = []
        for body in bodies:
            res = ingestor.ingest_body(body)
            if isinstance(res, IngestedSkeleton):
                accepted.append(res)
            else:
                detail = ''
                if res is RejectReason.WRONG_FRAME:
                    detail = f' ({ingestor.wrong_frame_detail()})'
                self.get_logger().warning(
                    f'body {body.body_id} in frame {body.frame_id!r} rejected: {res.value}'
                    f'{detail}', throttle_duration_sec=throttle)
        if not accepted:
            return
        cloud = skeletons_to_cloud([(s.body_id, s.joints) for s in accepted],
                                   self._scene.frame, accepted[0].stamp_ns)
        self._pub.publish(cloud)
        self._counts['published'] += 1

    # -- stats ---------------------------------------------------------------------------
    def stats(self) -> dict:
        """Counters as published on ``~/stats``."""
        ing = self._ingestors['marker_profile']
        s = ing.stats
        by_input = {k: g.stats() for k, g in self._gaps.items()}
        loss = {k: sum(v[k] for v in by_input.values()) for k in by_input['markers']}
        return {**self._counts, **loss, 'loss_by_input': by_input,
                'decode': dict(sorted(self._decode.items())),
                'empty_messages': s.empty_messages, 'accepted': s.accepted,
                'rejected': dict(s.rejected), 'total_rejected': s.total_rejected,
                'frames_seen': dict(s.frames_seen), 'wrong_frames': dict(s.wrong_frames),
                'expected_frames': list(ing.expected_frames),
                'outside_limit_after_transform': s.outside_limit_after_transform,
                'joints_dropped': dict(s.joints_dropped), 'track_resets': s.track_resets,
                'tracks_expired': s.tracks_expired}

    def _diagnostic_counters(self) -> dict:
        """Counters of the /diagnostics status: ``~/stats`` plus inputs and their publishers."""
        return {**self.stats(), 'inputs': len(self._subs),
                'input_publishers': sum(s.get_publisher_count() for s in self._subs)}

    def _publish_stats(self) -> None:
        if not self._stats_dirty:
            return
        self._stats_dirty = False
        self._stats_pub.publish(String(data=json.dumps(self.stats(), sort_keys=True)))


def main(args: list[str] | None = None) -> int:
    """Run the node until interrupted; returns the exit code."""
    return run_node(SkeletonIngestNode, NODE_NAME, args=args)


if __name__ == '__main__':
    raise SystemExit(main())
