"""
The rclpy side of ``hacoll demo``: a client of the node suite.

The robot is ``mock_ur_controller`` (the UR cell without a robot): the planner's start is the
controller's ``joint_states`` (the task's start at first), and the controller executes the
planned trajectory. The client watches the map being built, calls the planner's ``~/plan``
service, receives the trajectory on the UR driver topic and waits until the controller has
executed it, then compares where the arm is with the trajectory's last point.
"""

from __future__ import annotations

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
from hacoll_ros.core.robot_model import quat_from_matrix, RobotModel
from hacoll_ros.core.scene import Scene
from hacoll_ros.ros.names import COSTMAP_GRID, JOINT_STATES, OCCUPANCY, UR_CONTROLLER
from hacoll_ros.ros.qos import COMMAND_QOS, LATCHED_QOS

CONTROLLER_TOPIC = UR_CONTROLLER
#: The arm must end within this of the trajectory's last point, rad (the controller ends
#: exactly there; the joint state is its report).
GOAL_TOLERANCE = 1e-3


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
        self.status: list[dict] = []
        self.joint_state: JointState | None = None
        self.joint_states = 0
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

    def _on_status(self, msg: String) -> None:
        try:
            self.status.append(json.loads(msg.data))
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
        pose = self.robot.ee_pose(np.asarray(self.task.goal, dtype=float))
        quat = quat_from_matrix(pose[:3, :3])
        req = GetPlan.Request()
        req.start = PoseStamped()  # empty start: the current joint state
        req.goal.header.frame_id = self.scene.frame
        req.goal.pose.position.x, req.goal.pose.position.y, req.goal.pose.position.z = (
            float(v) for v in pose[:3, 3])
        (req.goal.pose.orientation.x, req.goal.pose.orientation.y,
         req.goal.pose.orientation.z, req.goal.pose.orientation.w) = (float(v) for v in quat)
        t0 = time.monotonic()
        res = self._call(self.plan_cli, req, 'the planner ~/plan service')
        final = ('succeeded', 'failed', 'canceled')
        self._wait(lambda: any(s.get('state') in final for s in self.status),
                   'the planner final status')
        status = [s for s in self.status if s.get('state') in final][-1]
        execution: dict = {'state': 'not sent'}
        if status.get('state') == 'succeeded':
            self._wait(lambda: self.trajectory is not None,
                       f'the trajectory on {CONTROLLER_TOPIC}')
            execution = self.wait_for_execution()
        return {'status': status, 'path_poses': len(res.plan.poses),
                'call_time': time.monotonic() - t0, 'execution': execution}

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
        traj = self.trajectory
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
