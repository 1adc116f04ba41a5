"""
The rclpy side of ``hacoll demo``: a client of the node suite.

Not a subcommand (``hacoll_ros/cli.py`` lists its commands by name): the client node that
:mod:`hacoll_ros.commands.demo` starts once the node processes are up, beside it because it is
the demo, not ROS glue the nodes share.

The robot is ``mock_ur_controller`` (the UR cell without a robot): the planner's start is the
controller's ``joint_states`` (the task's start at first), and the controller executes the
planned trajectory. The client watches the map being built, calls the planner's ``~/plan``
service, receives the trajectory on the UR driver topic and waits until the controller has
executed it, then compares where the arm is with the trajectory's last point.
"""

from __future__ import annotations

from dataclasses import dataclass
import json
import time
from pathlib import Path

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.srv import GetPlan
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from hacoll_ros.core.errors import HacollError
from hacoll_ros.core.maps.layers.live_human import LiveHumanOptions, LiveHumans
from hacoll_ros.core.robot.robot_model import quat_from_matrix, RobotModel
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.human.skeleton import CANONICAL_JOINTS
from hacoll_ros.core.planning.timing import TimedTrajectory
from hacoll_ros.ros.names import COSTMAP_GRID, JOINT_STATES, OCCUPANCY, SKELETON, UR_CONTROLLER
from hacoll_ros.ros.qos import COMMAND_QOS, LATCHED_QOS, SENSOR_QOS

CONTROLLER_TOPIC = UR_CONTROLLER
#: The arm must end within this of the trajectory's last point, rad (the controller ends
#: exactly there; the joint state is its report).
GOAL_TOLERANCE = 1e-3
#: Final states of a goal on the planner's ``~/status``.
FINAL_STATES = ('succeeded', 'failed', 'canceled')


class DemoStepError(HacollError):
    """A demo step did not complete before the deadline, or a node died."""


class DemoClient(Node):
    """Drives the demo: maps, trajectories and joint states in, services called."""

    def __init__(self, scene: Scene, deadline: float, supervisor=None,
                 task: str = 'a_to_b', controller: str = 'mock_ur_controller') -> None:
        super().__init__('hacoll_demo')
        #: Node name of the controller (``hacoll_ros.node_table.MOCK_CONTROLLER``).
        self.controller = controller
        self.scene = scene
        self.deadline = deadline
        self.supervisor = supervisor
        if task not in scene.tasks:
            raise DemoStepError(f'scene has no task {task!r}')
        self.task = scene.tasks[task]
        self.robot = RobotModel.from_scene(scene)
        self.joint_names = list(self.robot.joint_names)
        self.stats: dict[str, dict] = {}
        self.last_occupancy_rx = 0.0
        self.last_costmap_rx = 0.0
        self.costmap_msg: PointCloud2 | None = None
        self.trajectory: JointTrajectory | None = None
        self.trajectories_seen: list[JointTrajectory] = []   # every one, in arrival order
        self.status: list[dict] = []
        self.joint_state: JointState | None = None
        self.joint_states = 0
        #: The intrusion leg's records while it runs (:meth:`intrusion_leg`), else None.
        self.leg: dict | None = None
        #: (receive time, bodies) of the last ``human/skeleton`` frame.
        self.skeleton: tuple[float, dict] | None = None
        self.create_subscription(PointCloud2, SKELETON, self._on_skeleton, SENSOR_QOS)
        self.skeleton_pub = self.create_publisher(PointCloud2, SKELETON, SENSOR_QOS)
        self._skeleton_sent = -float('inf')     # monotonic time of the last frame sent, s
        self.create_timer(0.01, self._publish_person)
        self.create_subscription(JointState, JOINT_STATES, self._on_joint_state, COMMAND_QOS)
        for node in ('skeleton_ingest', 'occupancy_mapper', 'costmap_publisher', controller):
            self.create_subscription(String, f'{node}/stats',
                                     lambda m, n=node: self._on_stats(n, m), LATCHED_QOS)
        self.create_subscription(PointCloud2, OCCUPANCY, self._on_occupancy,
                                 LATCHED_QOS)
        self.create_subscription(PointCloud2, COSTMAP_GRID, self._on_costmap, LATCHED_QOS)
        self.create_subscription(JointTrajectory, CONTROLLER_TOPIC, self._on_trajectory,
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.create_subscription(String, 'stomp_planner/status', self._on_status, COMMAND_QOS)
        self.save_cli = self.create_client(Trigger, 'occupancy_mapper/save')
        self.plan_cli = self.create_client(GetPlan, 'stomp_planner/plan')
        self.stop_cli = self.create_client(Trigger, 'session_recorder/stop')

    # -- callbacks ----------------------------------------------------------------------------
    def _on_joint_state(self, msg: JointState) -> None:
        self.joint_state = msg
        self.joint_states += 1
        if self.leg is not None:
            q = self.arm_positions()
            if q is not None:
                self._anchor_leg(q, msg)
                self._on_leg_joint_state(q)

    def _anchor_leg(self, q: np.ndarray, msg: JointState) -> None:
        """
        Move the leg's time 0 back to when the arm started moving, by the joint state's stamp.

        The person's frames are timed from the trajectory's arrival on the controller topic as
        this node saw it; a loaded machine hands this node the message late, while the
        controller already runs it, and the person would come late to the motion. The first
        joint state off the trajectory's start (1 mrad) dates the start by its stamp (the
        controller's clock, ROS time here), converted to this node's monotonic clock; time 0
        only ever moves earlier, once per leg.
        """
        leg = self.leg
        if leg['t0'] is None or leg.get('anchored') or leg['planned'] is None:
            return
        if float(np.max(np.abs(q - leg['planned'].positions[0]))) < 1e-3:
            return
        leg['anchored'] = True
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if stamp_ns <= 0:
            return
        age = (self.get_clock().now().nanoseconds - stamp_ns) * 1e-9
        if 0.0 <= age <= 5.0:
            leg['t0'] = min(leg['t0'], time.monotonic() - age)

    def arm_positions(self) -> np.ndarray | None:
        """Return where the controller reports the arm (rad, the model's joints), or None."""
        from hacoll_ros.ros.trajectory_conversions import joint_state_vector
        if self.joint_state is None:
            return None
        return joint_state_vector(self.joint_state, self.joint_names)

    def _on_stats(self, node: str, msg: String) -> None:
        try:
            self.stats[node] = json.loads(msg.data)
        except ValueError:
            self.get_logger().warning(f'unreadable stats from {node}')

    def _on_occupancy(self, _msg: PointCloud2) -> None:
        self.last_occupancy_rx = time.monotonic()

    def _on_costmap(self, msg: PointCloud2) -> None:
        self.last_costmap_rx = time.monotonic()
        self.costmap_msg = msg

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        self.trajectory = msg
        self.trajectories_seen.append(msg)
        self._on_leg_trajectory(msg)

    def _on_status(self, msg: String) -> None:
        try:
            status = json.loads(msg.data)
            status['_received'] = time.monotonic()   # when the demo saw it (event timing)
            self.status.append(status)
        except ValueError:
            self.get_logger().warning('unreadable planner status')

    # -- waiting ------------------------------------------------------------------------------
    def expired(self) -> bool:
        """Tell whether the demo's deadline has passed."""
        return time.monotonic() > self.deadline

    def spin_for(self, seconds: float) -> None:
        """Process callbacks for ``seconds``; raise if a node died or time ran out."""
        import rclpy
        end = time.monotonic() + seconds
        while True:
            rclpy.spin_once(self, timeout_sec=max(0.0, min(0.05, end - time.monotonic())))
            if self.supervisor is not None:
                dead = self.supervisor.exited()
                if dead:
                    raise DemoStepError(f'node(s) exited early: {dead}; see the logs/ folder')
            if self.expired():
                raise DemoStepError('the demo ran out of time')
            if time.monotonic() >= end:
                return

    def _wait(self, predicate, what: str) -> None:
        while not predicate():
            if self.expired():
                raise DemoStepError(f'timed out waiting for {what}')
            self.spin_for(0.05)

    def wait_for_nodes(self) -> None:
        """Wait until every service of the pipeline is up."""
        for cli in (self.save_cli, self.plan_cli, self.stop_cli):
            self._wait(lambda c=cli: c.service_is_ready(), f'service {cli.srv_name}')
        self._wait(lambda: self.joint_state is not None and self.controller in self.stats,
                   f'joint states from {self.controller}')
        # the recorder's subscriptions need discovery too: give DDS a moment
        self.spin_for(1.0)

    def wait_for_final_costmap(self, quiet_s: float = 2.0) -> None:
        """Wait until H stops changing and a cost map newer than the last H has arrived."""
        def settled() -> bool:
            now = time.monotonic()
            return (self.costmap_msg is not None and self.last_occupancy_rx > 0
                    and now - self.last_occupancy_rx > quiet_s
                    and self.last_costmap_rx > self.last_occupancy_rx)
        self._wait(settled, 'the cost map of the replayed demonstrations')
        self.spin_for(1.0)  # the planner receives the same latched map

    def _call(self, cli, request, what: str):
        future = cli.call_async(request)
        self._wait(future.done, what)
        return future.result()

    def save_map(self) -> str:
        """Ask occupancy_mapper to write MAP.npz; return its path."""
        res = self._call(self.save_cli, Trigger.Request(), 'occupancy_mapper ~/save')
        if not res.success:
            raise DemoStepError(f'occupancy_mapper could not save the map: {res.message}')
        return res.message

    def plan_a_to_b(self) -> dict:
        """Call ``~/plan`` from the current state to B's end-effector pose; wait for the result."""
        seen = len(self.trajectories_seen)
        result = self.plan_to(np.asarray(self.task.goal, dtype=float),
                              self.get_clock().now().to_msg())
        goal_id = result['status'].get('goal_id')
        # a monitored goal is final when the arm is there (the call answered when it was sent)
        self._wait(lambda: self._final(goal_id) is not None, 'the planner final status')
        result['status'] = self._final(goal_id)
        execution: dict = {'state': 'not sent'}
        if result['status'].get('state') == 'succeeded':
            self._wait(lambda: self.trajectory is not None,
                       f'the trajectory on {CONTROLLER_TOPIC}')
            execution = self.wait_for_execution()
        result['execution'] = execution
        # the plan itself: the first trajectory after the call (speed-scaled continuations,
        # stamped replacements of it, may follow; the later legs' come after it)
        result['trajectory'] = (self.trajectories_seen[seen]
                                if len(self.trajectories_seen) > seen else self.trajectory)
        return result

    def plan_to(self, goal_q: np.ndarray, stamp) -> dict:
        """
        Call ``~/plan`` from the current state to the end-effector pose of ``goal_q``.

        The request's ``header.stamp`` is ``stamp``; the planner echoes it in ``goal_stamp``,
        which finds this goal's status. Returns when the goal has a final status or, for a
        monitored execution, when the trajectory was sent (the status then says ``accepted``;
        the final one follows when the arm is there).
        """
        pose = self.robot.ee_pose(np.asarray(goal_q, dtype=float))
        quat = quat_from_matrix(pose[:3, :3])
        req = GetPlan.Request()
        req.start = PoseStamped()  # empty start: the current joint state
        req.goal.header.frame_id = self.scene.frame
        req.goal.header.stamp = stamp
        req.goal.pose.position.x, req.goal.pose.position.y, req.goal.pose.position.z = (
            float(v) for v in pose[:3, 3])
        (req.goal.pose.orientation.x, req.goal.pose.orientation.y,
         req.goal.pose.orientation.z, req.goal.pose.orientation.w) = (float(v) for v in quat)
        t0 = time.monotonic()
        res = self._call(self.plan_cli, req, 'the planner ~/plan service')
        key = {'sec': stamp.sec, 'nanosec': stamp.nanosec}

        def mine() -> list[dict]:
            return [s for s in self.status if s.get('source') == 'plan'
                    and s.get('goal_stamp') == key]
        self._wait(lambda: bool(mine()), 'the planner status of the plan request')
        goal_id = mine()[0].get('goal_id')
        if not res.plan.poses:       # failed (or canceled): its final status follows
            self._wait(lambda: self._final(goal_id) is not None, 'the planner final status')
        status = self._final(goal_id) or mine()[-1]
        return {'status': status, 'path_poses': len(res.plan.poses),
                'call_time': time.monotonic() - t0}

    def wait_for_execution(self) -> dict:
        """Wait until the controller has executed (or refused) the trajectory; report it."""
        def stats() -> dict:
            return self.stats.get(self.controller, {})

        def ended() -> bool:
            s = stats()
            return s.get('completed', 0) >= 1 or s.get('rejected_total', 0) >= 1
        t0 = time.monotonic()
        self._wait(ended, f'{self.controller} executing the trajectory')
        self.spin_for(0.3)      # joint states after the end
        s = stats()
        last = np.asarray(self.trajectory.points[-1].positions, dtype=float)
        q = self.arm_positions()
        error = float(np.max(np.abs(q - last))) if q is not None else float('nan')
        return {'state': s.get('goal', {}).get('state', '?'),
                'accepted': s.get('accepted', 0), 'rejected': s.get('rejected_total', 0),
                'last_rejection': s.get('last_rejection', ''),
                'final_error_rad': error, 'wait_s': round(time.monotonic() - t0, 3),
                'final_positions': [] if q is None else q.tolist(),
                'at_goal': bool(error <= GOAL_TOLERANCE)}

    # -- the intrusion leg ----------------------------------------------------------------------
    def planner_parameters(self, names) -> dict:
        """Read ``names`` from stomp_planner (rcl_interfaces GetParameters)."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python
        cli = self.create_client(GetParameters, 'stomp_planner/get_parameters')
        self._wait(cli.service_is_ready, 'stomp_planner/get_parameters')
        res = self._call(cli, GetParameters.Request(names=list(names)),
                         'stomp_planner/get_parameters')
        self.destroy_client(cli)
        return {n: parameter_value_to_python(v) for n, v in zip(names, res.values)}

    def set_planner_parameters(self, values: dict) -> None:
        """Set stomp_planner parameters (rcl_interfaces SetParameters); raise when refused."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        cli = self.create_client(SetParameters, 'stomp_planner/set_parameters')
        self._wait(cli.service_is_ready, 'stomp_planner/set_parameters')
        req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                                for k, v in values.items()])
        res = self._call(cli, req, 'stomp_planner/set_parameters')
        self.destroy_client(cli)
        refused = [r.reason for r in res.results if not r.successful]
        if refused:
            raise DemoStepError(f'stomp_planner refused {values}: {refused}')

    def _on_skeleton(self, msg: PointCloud2) -> None:
        from hacoll_ros.ros.conversions import cloud_to_skeletons
        try:
            bodies = cloud_to_skeletons(msg)
        except HacollError as exc:
            self.get_logger().warning(f'unreadable skeleton frame: {exc}')
            return
        self.skeleton = (time.monotonic(), bodies)
        if self.leg is not None and bodies:
            self.leg['skeletons'].append((time.monotonic(), bodies))

    def _on_leg_joint_state(self, q: np.ndarray) -> None:
        leg = self.leg
        if leg is None or leg['t0'] is None:
            return
        now = time.monotonic()
        bodies = None
        if self.skeleton is not None and now - self.skeleton[0] <= BODY_STALE_S:
            bodies = self.skeleton[1] or None
        leg['records'].append((now - leg['t0'], q, bodies))

    def _on_leg_trajectory(self, msg: JointTrajectory) -> None:
        leg = self.leg
        if leg is None:
            return
        leg['trajectories'].append(msg)
        if leg['t0'] is not None:
            return
        leg['t0'] = time.monotonic()
        traj = timed_trajectory(msg, self.joint_names)
        leg['planned'] = traj
        person = leg['person']
        if person is None:
            return
        plan = plan_intrusion(person, traj, self.robot, visible_before=leg['visible_before'])
        leg['plan'] = plan
        frames = person.retargeted(plan.offset)
        leg['queue'] = [(float(t + plan.shift), f) for t, f in zip(person.times, frames)
                        if t >= plan.first_bag_s]
        if leg['queue'] and leg['queue'][0][1]:
            leg['hold'] = leg['queue'][0][1]
        leg['person_end'] = leg['queue'][-1][0] if leg['queue'] else 0.0

    def _publish_person(self) -> None:
        """
        Play the leg's person; between their frames, an empty frame every 0.1 s at most.

        The demo is the cell's person sensor: a live tracker that sees nobody says so (a
        silent one would be unknown to the planner's monitor, README *Live separation
        monitoring*).
        """
        self._publish_leg()
        now = time.monotonic()
        if now - self._skeleton_sent >= EMPTY_FRAME_PERIOD_S:
            from hacoll_ros.ros.conversions import skeletons_to_cloud
            self._skeleton_sent = now
            self.skeleton_pub.publish(skeletons_to_cloud({}, self.scene.frame,
                                                         self.get_clock().now().to_msg()))

    def _publish_leg(self) -> None:
        leg = self.leg
        if leg is None or (leg['t0'] is not None and not leg['queue']):
            return
        from hacoll_ros.ros.conversions import skeletons_to_cloud
        now = time.monotonic() - (leg['t0'] if leg['t0'] is not None else 0.0)
        due = [] if leg['t0'] is None else [f for t, f in leg['queue'] if t <= now]
        if not due:
            # before the reach is played: the person stands still where the playback starts
            if leg['hold'] and time.monotonic() - leg['held_at'] >= 1.0 / 30.0:
                leg['held_at'] = self._skeleton_sent = time.monotonic()
                self.skeleton_pub.publish(skeletons_to_cloud(
                    leg['hold'], self.scene.frame, self.get_clock().now().to_msg()))
            return
        leg['queue'] = [(t, f) for t, f in leg['queue'] if t > now]
        leg['skipped'] += len(due) - 1      # late ticks of a loaded machine: the latest only
        frame = due[-1]
        if frame:
            self._skeleton_sent = time.monotonic()
            self.skeleton_pub.publish(skeletons_to_cloud(frame, self.scene.frame,
                                                         self.get_clock().now().to_msg()))
            leg['published'] += 1

    def intrusion_leg(self, task_goal: np.ndarray, person: ReachPerson | None,
                      separation: float, settle_s: float = 30.0,
                      visible_before: float = 1.0) -> dict:
        """
        Plan to ``task_goal`` while ``person`` reaches into the motion; measure what happened.

        The person's frames go out on ``human/skeleton`` from the moment the trajectory
        reaches the controller topic, timed and aimed by :func:`plan_intrusion`. Recorded: every
        joint state with the body seen last (within :data:`BODY_STALE_S`), every skeleton frame,
        the planner's status events of the goal. Returns the leg's report (:meth:`judge`).
        """
        visible_before = float(visible_before)
        self.leg = {'person': person, 't0': None, 'trajectories': [], 'records': [],
                    'skeletons': [], 'queue': [], 'published': 0, 'skipped': 0,
                    'plan': None, 'planned': None, 'person_end': 0.0, 'hold': None,
                    'held_at': 0.0, 'visible_before': visible_before}
        if person is not None:
            # the person is there before the plan (the live constraint sees them), standing as
            # at the start of the playback (before the reach: the frames are not moved there)
            first = max(person.start_s - visible_before, 0.0)
            k = int(np.searchsorted(person.times, first))
            self.leg['hold'] = next((f for f in person.frames[k:] if f), None)
            self.spin_for(visible_before)
        stamp = self.get_clock().now().to_msg()
        result = self.plan_to(task_goal, stamp)
        leg = self.leg
        goal_id = result['status'].get('goal_id')
        if result['status'].get('state') == 'failed' or leg['t0'] is None:
            self.leg = None
            return self.judge(leg, result, goal_id, separation, 'no trajectory was executed: '
                              + str(result['status'].get('reason', '')))
        end = time.monotonic() + leg['planned'].duration + settle_s

        def settled() -> bool:
            last = leg['trajectories'][-1]
            q = self.arm_positions()
            goal = np.asarray(last.points[-1].positions, dtype=float)
            person_done = not leg['queue'] and (
                time.monotonic() - leg['t0'] > leg['person_end'] + BODY_STALE_S)
            final = self._final(goal_id) is not None
            return (final and person_done and q is not None
                    and float(np.max(np.abs(q - goal))) <= GOAL_TOLERANCE)
        why = ''
        while not settled():
            if time.monotonic() > end:
                why = (f'the arm was not at the goal {settle_s:g} s after the planned end '
                       f'(final status: {self._final(goal_id)})')
                break
            self.spin_for(0.05)
        self.spin_for(0.3)
        self.leg = None
        return self.judge(leg, result, goal_id, separation, why)

    def _final(self, goal_id) -> dict | None:
        finals = [s for s in self.status if s.get('goal_id') == goal_id
                  and s.get('state') in FINAL_STATES]
        return finals[-1] if finals else None

    def judge(self, leg: dict, result: dict, goal_id, separation: float, why: str) -> dict:
        """
        Report the leg: events, separations, goal, and whether the person was protected.

        ``predicted_clearance``: the least clearance between each skeleton frame's bodies and
        the rest of the first trajectory from that frame's time on (the motion the arm would
        have made without a reaction): below ``separation`` the person reached into the path.
        ``min_separation``: the least clearance of the executed motion (the controller's joint
        states while the arm moves, robot sample spheres by forward kinematics) to the body
        seen at that instant (body-model capsules); ``min_separation_held``: the same while
        the arm is held still (a person may come closer to a stopped arm).
        """
        events = []
        t0 = leg['t0']
        for s in self.status:
            if s.get('goal_id') != goal_id or s.get('state') == 'accepted':
                continue
            event = {k: s.get(k) for k in ('state', 'separation', 'margin', 'reason',
                                           'replans', 'pauses')}
            # s since the trajectory reached the controller topic (the leg's clock)
            event['t'] = None if t0 is None else round(s['_received'] - t0, 3)
            events.append(event)
        reacted = [e for e in events if e['state'] in ('replanned', 'paused')]
        # the separation while the arm moves (joint speed from neighbouring joint states) is
        # what the monitor answers for; a person reaching to the arm held still is reported
        least, least_t, n_with = float('inf'), None, 0
        held, n_held = float('inf'), 0
        prev = None
        for t, q, bodies in leg['records']:
            moving = prev is None or (t > prev[0] and float(np.max(np.abs(q - prev[1])))
                                      / (t - prev[0]) > MOVING_RAD_S)
            if prev is not None and t <= prev[0]:
                moving = True
            prev = (t, q)
            if not bodies:
                continue
            c = float(clearance(self.robot, q, bodies)[0])
            if moving:
                n_with += 1
                if c < least:
                    least, least_t = c, t
            else:
                n_held += 1
                held = min(held, c)
        predicted = float('inf')
        traj = leg['planned']
        if traj is not None and leg['skeletons']:
            ts = np.arange(0.0, traj.duration + 0.02, 0.02)
            pts = self.robot.sample_points(traj.sample(ts)[0])
            for rx, bodies in leg['skeletons'][::2]:
                later = ts >= rx - t0
                if not later.any():
                    continue
                humans = LiveHumans(LiveHumanOptions(separation_distance=0.0,
                                                     prediction_horizon=0.0))
                humans.update(bodies, 0.0, 0.0)
                c, _ = humans.query(pts[later], self.robot.point_radii)
                predicted = min(predicted, float(c.min()))
        final = self._final(goal_id)
        # speed and separation monitoring: slowing down is a reaction too (no event)
        speed = {k: (final or {}).get(k) for k in ('least_fraction', 'reduced_speed_s',
                                                   'halts', 'appeared_within_sp')}
        if speed['least_fraction'] is not None and speed['least_fraction'] < 1.0:
            reacted = reacted + [{'state': 'slowed', 'least_fraction':
                                  speed['least_fraction']}]
        last = leg['trajectories'][-1] if leg['trajectories'] else None
        q = self.arm_positions()
        err = (float(np.max(np.abs(q - np.asarray(last.points[-1].positions))))
               if last is not None and q is not None else float('nan'))
        reached = (not why and final is not None and err <= GOAL_TOLERANCE
                   and final.get('state') == 'succeeded')
        problems = []
        if not reached:
            problems.append('the goal was not reached' + (f': {why}' if why else
                            f' (final status {final}, arm {err:.3g} rad from the end)'))
        if leg['person'] is not None:
            if not np.isfinite(predicted) or predicted >= separation:
                problems.append(f'the person never reached into the planned path (closest '
                                f'{predicted:.3f} m, separation_distance {separation} m): '
                                'the intrusion did not happen')
            elif not reacted:
                problems.append(f'the person was not protected: they reached into the path '
                                f'({predicted:.3f} m from the planned motion) and the planner '
                                'neither slowed, replanned nor stopped')
            if n_with == 0:
                problems.append('no joint state of the moving arm was recorded with the '
                                'person present')
            elif least < separation:
                seen = speed['appeared_within_sp']
                if seen:        # no monitor could have: the body appeared within S_p
                    problems.append(f'the person was not protected: the arm came within '
                                    f'{least:.3f} m of the body (separation_distance '
                                    f'{separation} m) at t = {least_t:.2f} s; it appeared '
                                    f"{seen['separation']:.3f} m from the moving arm, within "
                                    f"S_p {seen['protective']:.3f} m (appeared_within_sp)")
                else:
                    problems.append(f'the person was not protected: the arm came within '
                                    f'{least:.3f} m of the body (separation_distance '
                                    f'{separation} m) at t = {least_t:.2f} s: the monitor '
                                    'did not keep S_p (separation_violated)')
        plan = leg['plan']
        return {
            'goal_id': goal_id, 'events': events, 'reacted': len(reacted),
            'trajectories': len(leg['trajectories']),
            'planned_duration': None if traj is None else traj.duration,
            'reach': None if plan is None else {
                'bag': leg['person'].source, 'hand': leg['person'].hand,
                't_target': plan.t_target, 'target': plan.target.tolist(),
                'moved_m': float(np.linalg.norm(plan.offset)),
                'first_bag_s': plan.first_bag_s, 'shift_s': plan.shift,
                # the recorded reach on the leg's clock (s since the trajectory was sent)
                'starts_t': leg['person'].start_s + plan.shift,
                'arrives_t': leg['person'].arrive_s + plan.shift,
                'leaves_t': leg['person'].leave_s + plan.shift,
                'ends_t': leg['person'].end_s + plan.shift},
            'frames_published': leg['published'], 'frames_late': leg['skipped'],
            'predicted_clearance': predicted, 'min_separation': least,
            'min_separation_t': least_t, 'joint_states_with_body': n_with,
            'min_separation_held': held, 'joint_states_held': n_held,
            'separation_distance': separation, 'final': final, 'speed': speed,
            'verdict': _verdict(final, least, separation),
            'final_error_rad': err, 'goal_reached': reached,
            'protected': not problems, 'problems': problems,
        }

    def stop_recorder(self) -> str:
        """Stop and finalize the session recording; return the recorder's message."""
        self.spin_for(1.0)  # let the last messages reach the recorder
        res = self._call(self.stop_cli, Trigger.Request(), 'session_recorder ~/stop')
        if not res.success:
            raise DemoStepError(f'session_recorder could not stop: {res.message}')
        return res.message

    # -- reporting ----------------------------------------------------------------------------
    def summary_map(self) -> str:
        """One line about the map built so far."""
        occ = self.stats.get('occupancy_mapper', {})
        return f"{occ.get('frames', '?')} body frames, max H {occ.get('max_count', '?')}"

    def summary(self, result: dict, out: Path, map_path: str) -> dict:
        """Summary mapping of the run; writes the trajectory JSON beside it."""
        from hacoll_ros.ros.trajectory_conversions import check_jtc_trajectory
        status = result['status']
        traj = result.get('trajectory', self.trajectory)
        problems = (['no trajectory received: ' + str(status.get('reason'))] if traj is None
                    else check_jtc_trajectory(traj, self.joint_names, limits=self.robot.limits))
        execution = result.get('execution', {'state': 'not sent'})
        traj_json = out / 'trajectory.json'
        if traj is not None:
            traj_json.write_text(json.dumps({
                'joint_names': list(traj.joint_names),
                'points': [{'positions': list(p.positions), 'velocities': list(p.velocities),
                            'accelerations': list(p.accelerations),
                            'time_from_start': p.time_from_start.sec
                            + 1e-9 * p.time_from_start.nanosec} for p in traj.points]},
                indent=1), encoding='utf-8')
        ingest = self.stats.get('skeleton_ingest', {})
        rejected = ingest.get('rejected', {})
        sessions = sorted((out / 'sessions').glob('*')) if (out / 'sessions').exists() else []
        return {
            'planner_state': status.get('state'), 'reason': status.get('reason', ''),
            'trajectory_valid': traj is not None and not problems, 'problems': problems,
            'trajectory_points': 0 if traj is None else len(traj.points),
            'trajcost': float(status.get('trajcost') or float('nan')),
            'trajlen': float(status.get('trajlen') or float('nan')),
            'exec_time': float(status.get('exec_time') or float('nan')),
            'plan_time': float(status.get('plan_time') or float('nan')),
            'frames': ingest.get('accepted', 0),
            'lost_ingest': ingest.get('lost', 0),
            'map_frames': self.stats.get('occupancy_mapper', {}).get('frames', 0),
            'lost_mapper': self.stats.get('occupancy_mapper', {}).get('lost', 0),
            'rejected': sum(rejected.values()) if isinstance(rejected, dict) else rejected,
            'map': map_path, 'session': str(sessions[-1]) if sessions else '(none)',
            'trajectory_json': str(traj_json),
            'execution': execution,
            'executed': bool(execution.get('at_goal')) and execution.get('state') == 'succeeded',
        }


# -- the intrusion leg: a person from a bundled reach bag ------------------------------------
#: The bag's custom data that times its reach (``hacoll_ros.sim.human_demos``), s from its start.
REACH_KEYS = ('hand', 'start_s', 'arrive_s', 'leave_s', 'end_s')
#: The reaching hand's joints moved onto the robot's path, with their share of the move (the
#: elbow follows half way, the shoulder stays).
REACH_JOINTS = {'wrist': 1.0, 'hand': 1.0, 'handtip': 1.0, 'thumb': 1.0, 'elbow': 0.5}
#: rad/s, the arm moves when a joint is faster than this (between neighbouring joint states).
MOVING_RAD_S = 1e-3
#: s, a body not seen for this long no longer counts as present (the planner's default
#: ``staleness_timeout``).
BODY_STALE_S = 0.5
#: Period of the empty frames the demo sends while it shows no person, s (the monitor's
#: tracker goes silent after its staleness_timeout, 0.5 s by default).
EMPTY_FRAME_PERIOD_S = 0.1


@dataclass
class ReachPerson:
    """
    The person of a reach bag, in the workspace frame, frame by frame.

    Attributes
    ----------
    times
        s from the bag's first message (log times), (F,).
    frames
        Bodies of each frame: body id -> (32, 3) canonical joints, m (NaN rows: not provided).
    hand
        ``'left'`` or ``'right'``: the hand that reaches.
    start_s, arrive_s, leave_s, end_s
        The reach: leaves the work motion, arrives, holds, is back (s, bag time).
    source
        The bag.

    """

    times: np.ndarray
    frames: list
    hand: str
    start_s: float
    arrive_s: float
    leave_s: float
    end_s: float
    source: str

    def weight(self, t: np.ndarray) -> np.ndarray:
        """Return the reach blend (minimum jerk) in [0, 1] at bag times ``t``, s."""
        def ramp(x):
            x = np.clip(x, 0.0, 1.0)
            return x ** 3 * (10 - 15 * x + 6 * x ** 2)
        t = np.asarray(t, dtype=float)
        up = ramp((t - self.start_s) / max(self.arrive_s - self.start_s, 1e-6))
        down = ramp((t - self.leave_s) / max(self.end_s - self.leave_s, 1e-6))
        return up * (1.0 - down)

    def held_hand(self) -> np.ndarray:
        """Return where the reaching hand is while it holds (mean over the hold), m, (3,)."""
        k = CANONICAL_JOINTS.index(f'hand_{self.hand}')
        held = [j[k] for t, f in zip(self.times, self.frames)
                if self.arrive_s <= t <= self.leave_s for j in f.values()
                if np.all(np.isfinite(j[k]))]
        if not held:
            raise DemoStepError(f'{self.source}: no frame shows the {self.hand} hand during '
                                f'the reach ({self.arrive_s}-{self.leave_s} s)')
        return np.mean(held, axis=0)

    def retargeted(self, offset: np.ndarray) -> list:
        """Return the frames with the reach moved by ``offset`` (m, (3,)) at full blend."""
        w = self.weight(self.times)
        rows = [(CANONICAL_JOINTS.index(f'{name}_{self.hand}'), share)
                for name, share in REACH_JOINTS.items()]
        out = []
        for wi, frame in zip(w, self.frames):
            moved = {}
            for body_id, joints in frame.items():
                j = np.array(joints, dtype=float)
                for k, share in rows:
                    j[k] += share * wi * np.asarray(offset, dtype=float)
                moved[body_id] = j
            out.append(moved)
        return out


def load_reach_person(bag: str | Path, scene: Scene, profile: str = 'azure_kinect'
                      ) -> ReachPerson:
    """
    Read a reach bag (``bags/reach/trial_NN``) into the workspace frame.

    The bag's MarkerArrays are decoded and transformed as ``skeleton_ingest`` does (the scene's
    camera extrinsic, the profile's joint mapping and checks); its custom data
    ``hacoll.reach.*`` says when the hand reaches (DemoStepError when it has none).
    """
    from hacoll_ros.core.human.skeleton import get_profile, SkeletonIngestor
    from hacoll_ros.io.bags import BagReadReport, open_bag
    from hacoll_ros.io.marker_cdr import bodies_from_marker_array_cdr
    from hacoll_ros.io.map_builder import MARKER_ARRAY
    handle = open_bag(bag)
    custom = handle.custom_data
    missing = [k for k in REACH_KEYS if f'hacoll.reach.{k}' not in custom]
    if missing:
        raise DemoStepError(f'{bag} is not a reach bag: its custom data has no '
                            f'{", ".join("hacoll.reach." + k for k in missing)}')
    prof = get_profile(profile)
    ingestor = SkeletonIngestor.from_scene(scene, prof)
    report = BagReadReport()
    times, frames, t0 = [], [], None
    for m in handle.raw_messages(None, report):
        if m.msgtype != MARKER_ARRAY:
            continue
        t0 = m.log_time_ns if t0 is None else t0
        bodies = ingestor.ingest(bodies_from_marker_array_cdr(m.data, prof))
        times.append((m.log_time_ns - t0) * 1e-9)
        frames.append({s.body_id: s.joints for s in bodies})
    if not report.ok:
        raise DemoStepError(f'{bag}: {report.summary()}')
    if not any(frames):
        raise DemoStepError(f'{bag}: no body passed the ingest checks '
                            f'({ingestor.wrong_frame_detail()})')
    r = {k: custom[f'hacoll.reach.{k}'] for k in REACH_KEYS}
    return ReachPerson(np.asarray(times), frames, r['hand'], float(r['start_s']),
                       float(r['arrive_s']), float(r['leave_s']), float(r['end_s']), str(bag))


@dataclass
class IntrusionPlan:
    """
    When and where the person reaches into the executing motion.

    Attributes
    ----------
    t_target
        Trajectory time (s) at which the tool passes the reached point.
    target
        The reached point: the tool position at ``t_target``, m.
    offset
        How far the recorded reach was moved to get there, m, (3,).
    shift
        Trajectory time = bag time + ``shift``, s.
    first_bag_s
        The first bag time played, s.

    """

    t_target: float
    target: np.ndarray
    offset: np.ndarray
    shift: float
    first_bag_s: float


def plan_intrusion(person: ReachPerson, traj: TimedTrajectory, robot: RobotModel,
                   window: tuple[float, float] = (0.45, 0.85), hand_lead: float = 0.3,
                   visible_before: float = 1.0) -> IntrusionPlan:
    """
    Time and aim the recorded reach at the motion the arm has just started.

    The reached point is the tool position, within ``window`` (fractions of the duration), that
    is nearest to where the recorded hand holds; the hand arrives there ``hand_lead`` s before
    the tool would. Playback starts ``visible_before`` s before the reach, not before the
    motion started (then later in the bag).
    """
    ts = np.linspace(window[0] * traj.duration, window[1] * traj.duration, 101)
    ee = robot.ee_position(traj.sample(ts)[0])
    held = person.held_hand()
    k = int(np.argmin(np.linalg.norm(ee - held, axis=1)))
    shift = float(ts[k]) - hand_lead - person.arrive_s
    first = max(person.start_s - visible_before, -shift, 0.0)
    return IntrusionPlan(float(ts[k]), ee[k], ee[k] - held, shift, first)


def timed_trajectory(msg: JointTrajectory, joint_names) -> TimedTrajectory:
    """Return the JointTrajectory as the controller executes it (positions, velocities, ...)."""
    from hacoll_ros.ros.trajectory_conversions import joint_trajectory_arrays
    t, q, v, a = joint_trajectory_arrays(msg, joint_names)
    return TimedTrajectory(t - t[0] if t[0] > 0 else t, q, np.nan_to_num(v), np.nan_to_num(a))


def clearance(robot: RobotModel, q: np.ndarray, bodies: dict) -> np.ndarray:
    """Least robot-sphere to body-capsule surface distance (m) of configurations (M, dof)."""
    humans = LiveHumans(LiveHumanOptions(separation_distance=0.0, prediction_horizon=0.0))
    humans.update(bodies, 0.0, 0.0)
    c, _ = humans.query(robot.sample_points(np.atleast_2d(q)), robot.point_radii)
    return c


def _verdict(final: dict | None, least: float, separation: float) -> str:
    """
    Return the honest verdict of a monitored goal (issue 15 item 5).

    ``appeared_within_sp``: a body appeared within S_p of the moving arm (no monitor could
    keep it); ``separation_violated``: the monitor did not keep S_p; otherwise ``protected``
    (or ``protected (the goal failed)``).
    """
    failure = (final or {}).get('failure') or ''
    if failure in ('appeared_within_sp', 'separation_violated'):
        return failure
    if least < separation:
        seen = (final or {}).get('appeared_within_sp')
        return 'appeared_within_sp' if seen else 'separation_violated'
    return 'protected' if (final or {}).get('state') == 'succeeded' else \
        'protected (the goal failed)'
