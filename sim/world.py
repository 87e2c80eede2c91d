"""The pybullet world: static course geometry and the obstacle proximity queries.

pybullet runs in DIRECT mode with an explicit client id, so several worlds can coexist in one
process (tests, a synthetic study). It holds the course's boxes and answers the broad phase:
each agent is a collision-only sphere of radius ``beta_range + margin``, and one
``performCollisionDetection`` lists every (agent, box) pair whose surfaces are that close. The
narrow phase then projects each agent exactly onto its candidate boxes every tick (numba), which
gives the beta-agents of the flocking controller and, closer than the drone radius, wall crashes.
The broad phase is repeated whenever an agent has moved ``margin`` since the last one, so no box
within ``beta_range`` can be missed. Agents never collide with each other inside pybullet
(collision filter groups); agent-agent contact comes from the flocking graph.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from sim.course import Box, Course
from sim.flocking import closest_on_boxes, moved_beyond

_GROUP_STATIC, _GROUP_AGENT = 1, 2
_PARKED = (0.0, 0.0, -1.0e4)  # where removed agents are put, far from everything


@dataclass(frozen=True)
class ObstacleContacts:
    """Beta-agents of one tick, sorted by (agent, box)."""

    agent: np.ndarray  # (K,) int agent index
    box: np.ndarray  # (K,) int index into BulletWorld.boxes
    surface: np.ndarray  # (K, 3) nearest point on the box surface
    normal: np.ndarray  # (K, 3) outward unit normal of the box at that point
    distance: np.ndarray  # (K,) agent centre to surface (m); <= 0 means inside

    @staticmethod
    def empty() -> ObstacleContacts:
        z = np.zeros(0, dtype=np.int64)
        return ObstacleContacts(z, z, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))


class BulletWorld:
    """Static boxes of a course plus one broad-phase sphere per agent, in a private DIRECT client."""

    def __init__(
        self, course: Course, n_agents: int, beta_range: float, margin: float = 1.0
    ) -> None:
        self.course = course
        self.beta_range = float(beta_range)
        self.margin = float(margin)
        self.boxes: list[Box] = course.obstacles()
        self.centers = np.array([b.center for b in self.boxes], dtype=float).reshape(-1, 3)
        self.halves = np.array([b.half_extents for b in self.boxes], dtype=float).reshape(-1, 3)
        self.rotations = np.array([b.rotation() for b in self.boxes], dtype=float).reshape(-1, 3, 3)
        self.client = pb.connect(pb.DIRECT)
        self._box_of_body: dict[int, int] = {}
        self._agent_of_body: dict[int, int] = {}
        c = self.client
        pb.setGravity(0, 0, 0, physicsClientId=c)
        for i, box in enumerate(self.boxes):
            shape = pb.createCollisionShape(
                pb.GEOM_BOX, halfExtents=list(box.half_extents), physicsClientId=c
            )
            quat = pb.getQuaternionFromEuler([0.0, 0.0, math.radians(box.yaw_deg)])
            body = pb.createMultiBody(
                0, shape, basePosition=list(box.center), baseOrientation=quat, physicsClientId=c
            )
            pb.setCollisionFilterGroupMask(body, -1, _GROUP_STATIC, _GROUP_AGENT, physicsClientId=c)
            self._box_of_body[body] = i
        sphere = pb.createCollisionShape(
            pb.GEOM_SPHERE, radius=self.beta_range + self.margin, physicsClientId=c
        )
        self.agent_bodies: list[int] = []
        for i in range(n_agents):
            body = pb.createMultiBody(1.0, sphere, basePosition=_PARKED, physicsClientId=c)
            pb.setCollisionFilterGroupMask(body, -1, _GROUP_AGENT, _GROUP_STATIC, physicsClientId=c)
            self._agent_of_body[body] = i
            self.agent_bodies.append(body)
        self._active = np.ones(n_agents, dtype=bool)
        self._anchor = np.full((n_agents, 3), np.inf)  # positions at the last broad phase
        self._cand_agent = np.zeros(0, dtype=np.int64)
        self._cand_box = np.zeros(0, dtype=np.int64)
        self.broad_phases = 0

    # ------------------------------------------------------------------------------------------
    def remove_agent(self, i: int) -> None:
        """Take a crashed agent out of the queries for good."""
        if self._active[i]:
            self._active[i] = False
            body = self.agent_bodies[i]
            pb.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=self.client)
            pb.resetBasePositionAndOrientation(
                body, _PARKED, (0, 0, 0, 1), physicsClientId=self.client
            )

    def _broad_phase(self, pos: np.ndarray) -> None:
        c = self.client
        reset = pb.resetBasePositionAndOrientation
        ident = (0.0, 0.0, 0.0, 1.0)
        bodies = self.agent_bodies
        active = self._active
        for i in np.flatnonzero(active).tolist():
            reset(bodies[i], pos[i].tolist(), ident, physicsClientId=c)
        pb.performCollisionDetection(physicsClientId=c)
        agent_of, box_of = self._agent_of_body, self._box_of_body
        pairs = set()
        for cp in pb.getContactPoints(physicsClientId=c):
            a, b = cp[1], cp[2]
            if a in agent_of:
                pairs.add((agent_of[a], box_of[b]))
            else:
                pairs.add((agent_of[b], box_of[a]))
        ordered = sorted(pairs)
        self._cand_agent = np.array([p[0] for p in ordered], dtype=np.int64)
        self._cand_box = np.array([p[1] for p in ordered], dtype=np.int64)
        self._anchor = np.where(active[:, None], pos, np.inf)
        self.broad_phases += 1

    def query(self, pos: np.ndarray) -> ObstacleContacts:
        """Nearest points on every box within ``beta_range`` of each agent not removed."""
        active = self._active
        if moved_beyond(pos, self._anchor, active, self.margin):
            self._broad_phase(pos)
        agent, box, surface, normal, distance = closest_on_boxes(
            pos, active, self._cand_agent, self._cand_box, self.centers, self.rotations,
            self.halves, self.beta_range,
        )  # fmt: skip
        return ObstacleContacts(agent, box, surface, normal, distance)

    def close(self) -> None:
        if self.client >= 0:
            pb.disconnect(physicsClientId=self.client)
            self.client = -1

    def __enter__(self) -> BulletWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        # At interpreter shutdown pybullet may already be torn down; nothing is left to release.
        with contextlib.suppress(Exception):
            self.close()
