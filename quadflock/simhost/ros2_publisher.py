"""What the sim-host publishes as ROS 2 standard messages, beside our own topics (docs/notes/ros2.md).

Every ``every`` ticks (10: 100 Hz), per robot: ``/robot_<i>/joint_states`` (sensor_msgs/JointState,
joints named as in the URDF, our wire order), ``/robot_<i>/odometry`` (nav_msgs/Odometry, world ->
``robot_<i>/trunk``), ``/robot_<i>/foot_wrench/<leg>`` (geometry_msgs/WrenchStamped, the foot's
normal contact force); for the team one ``/tf`` (world -> each trunk and each foot). With the
perceived obstacles, ``/world/obstacle_markers``; with every ``plan_every``-th plan step of each
agent, ``/robot_<i>/planned_path`` (visualization_msgs/MarkerArray, built from the Plan alone, so
the agent's ``--ros2`` publication of it is the same bytes). Header stamps are sim time, the
LowState's of the same tick.

Each message goes on ``qf/<team>/ros/<topic>`` through the sim-host's publisher (the recorder logs
it as channel ``/<topic>``) and, in the ``--ros2`` mode, to rmw_zenoh's key with its attachment.
Only reads the sim state: the control loop is untouched.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ..common import a1, msgs, ros2
from ..common.ros2_node import Ros2Node

STD_EVERY = 10  # ticks: 100 Hz at the 1 kHz sim step
PLAN_EVERY = 10  # plan steps: 10 Hz of the 100 Hz plans


class StandardTopics:
    def __init__(self, ids: list[int], foot_geoms: dict[int, np.ndarray], root: str,
                 publisher: Callable[[str], Callable[[bytes], None]], node: Ros2Node | None = None,
                 every: int = STD_EVERY, plan_every: int = PLAN_EVERY):
        """``publisher(key)``: the sim-host's publish-and-record function for a key (declared once)."""
        if every < 1 or plan_every < 1:
            raise ValueError(f"standard topics: every/plan_every must be >= 1 (got {every}/{plan_every})")
        self.ids, self.every, self.plan_every, self.node = list(ids), every, plan_every, node
        self._feet = foot_geoms
        self._names = list(a1.JOINT_NAMES)
        self._root, self._publisher = root, publisher
        self._pubs: dict[str, Callable[[bytes], None]] = {}
        self.published = 0
        self.bad_plans = 0

    def _emit(self, topic: str, typ: str, msg: Any, to_ros: bool = True) -> None:
        self._emit_cdr(topic, typ, ros2.encode(msg, typ), to_ros)

    def _emit_cdr(self, topic: str, typ: str, payload: bytes, to_ros: bool = True) -> None:
        pub = self._pubs.get(topic)
        if pub is None:
            pub = self._pubs[topic] = self._publisher(ros2.qf_key(self._root, topic))
        pub(payload)
        if to_ros and self.node is not None:
            self.node.publish(topic, typ, payload)
        self.published += 1

    def due(self, tick: int) -> bool:
        return tick % self.every == 0

    def publish_state(self, t: float, states: dict[int, Any], geom_xpos: np.ndarray) -> None:
        """JointState, Odometry, foot wrenches per robot and one TFMessage, from the states of LowState k."""
        tfs = []
        for i in self.ids:
            st = states[i]
            self._emit(ros2.joint_states_topic(i), ros2.JOINT_STATE,
                       ros2.joint_state(t, self._names, st.q, st.dq, st.tau))
            self._emit(ros2.odometry_topic(i), ros2.ODOMETRY, ros2.odometry(t, i, st.pos, st.quat, st.vel, st.omega))
            tfs.append(ros2.transform(t, ros2.WORLD_FRAME, ros2.trunk_frame(i), st.pos, st.quat))
            feet = geom_xpos[self._feet[i]]
            for leg, p, fz in zip(ros2.FOOT_NAMES, feet, st.foot_force):
                tfs.append(ros2.transform(t, ros2.WORLD_FRAME, ros2.foot_frame(i, leg), p))
                self._emit_cdr(ros2.foot_wrench_topic(i, leg), ros2.WRENCH, ros2.foot_wrench_cdr(t, i, leg, fz))
        self._emit(ros2.TF_TOPIC, ros2.TF, ros2.tf_message(tfs))

    def publish_obstacles(self, t: float, xy_r: np.ndarray) -> None:
        self._emit(ros2.OBSTACLE_TOPIC, ros2.MARKERS, ros2.obstacle_markers(t, xy_r))

    def on_plan(self, payload: bytes) -> None:
        """A received Plan (any thread): every ``plan_every``-th step's predicted COM path, logged
        (the agent publishes it to ROS itself in its ``--ros2`` mode)."""
        step = ros2.plan_step(payload)
        if step is not None and step % self.plan_every:
            return
        try:
            plan = msgs.decode_checked(payload, "Plan")
        except msgs.MessageError:
            self.bad_plans += 1
            return
        if int(plan.step) % self.plan_every == 0:
            self._emit(ros2.planned_path_topic(int(plan.agent_id)), ros2.MARKERS, ros2.planned_path(plan),
                       to_ros=False)

    def close(self) -> None:
        if self.node is not None:
            self.node.close()
