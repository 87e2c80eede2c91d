"""The pybullet world: static course geometry and the obstacle proximity queries.

pybullet runs in DIRECT mode with an explicit client id, so several worlds can coexist in one
process (tests, a synthetic study). Each agent is a collision-only sphere whose radius is the
obstacle interaction range; one ``performCollisionDetection`` per tick then yields, for every
agent, the nearest point of every box within that range. Those points are the beta-agents of the
flocking controller and, closer than the drone radius, wall crashes. Agents never collide with
each other inside pybullet (collision filter groups); agent-agent contact is found from the
neighbour pairs of the flocking graph.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from sim.course import Box, Course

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
    """Static boxes of a course plus one query sphere per agent, in a private DIRECT client."""

    def __init__(self, course: Course, n_agents: int, query_range: float) -> None:
        self.course = course
        self.query_range = float(query_range)
        self.boxes: list[Box] = course.obstacles()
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
        sphere = pb.createCollisionShape(pb.GEOM_SPHERE, radius=self.query_range, physicsClientId=c)
        self.agent_bodies: list[int] = []
        for i in range(n_agents):
            body = pb.createMultiBody(1.0, sphere, basePosition=_PARKED, physicsClientId=c)
            pb.setCollisionFilterGroupMask(body, -1, _GROUP_AGENT, _GROUP_STATIC, physicsClientId=c)
            self._agent_of_body[body] = i
            self.agent_bodies.append(body)
        self._active = np.ones(n_agents, dtype=bool)

    # ------------------------------------------------------------------------------------------
    def remove_agent(self, i: int) -> None:
        """Take a crashed agent out of the queries for good."""
        if self._active[i]:
            self._active[i] = False
            body = self.agent_bodies[i]
            pb.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=self.client)
            pb.resetBasePositionAndOrientation(body, _PARKED, (0, 0, 0, 1), physicsClientId=self.client)

    def query(self, pos: np.ndarray, alive: np.ndarray) -> ObstacleContacts:
        """Nearest points on every box within ``query_range`` of each alive agent."""
        c = self.client
        reset = pb.resetBasePositionAndOrientation
        ident = (0.0, 0.0, 0.0, 1.0)
        bodies = self.agent_bodies
        for i in np.flatnonzero(alive).tolist():
            if not self._active[i]:
                continue
            reset(bodies[i], pos[i].tolist(), ident, physicsClientId=c)
        pb.performCollisionDetection(physicsClientId=c)
        points = pb.getContactPoints(physicsClientId=c)
        if not points:
            return ObstacleContacts.empty()
        agents, boxes, surf, norm = [], [], [], []
        box_of, agent_of = self._box_of_body, self._agent_of_body
        for cp in points:
            a, b = cp[1], cp[2]
            if a in agent_of:  # B is the box: normal on B points out of the box
                agents.append(agent_of[a])
                boxes.append(box_of[b])
                surf.append(cp[6])
                norm.append(cp[7])
            else:  # A is the box: the normal on B points into it
                agents.append(agent_of[b])
                boxes.append(box_of[a])
                surf.append(cp[5])
                n = cp[7]
                norm.append((-n[0], -n[1], -n[2]))
        agent = np.asarray(agents, dtype=np.int64)
        box = np.asarray(boxes, dtype=np.int64)
        surface = np.asarray(surf, dtype=float)
        normal = np.asarray(norm, dtype=float)
        distance = self.query_range + np.asarray([cp[8] for cp in points])
        order = np.lexsort((box, agent))
        keep = order[distance[order] < self.query_range]
        return ObstacleContacts(agent[keep], box[keep], surface[keep], normal[keep], distance[keep])

    def close(self) -> None:
        if self.client >= 0:
            pb.disconnect(physicsClientId=self.client)
            self.client = -1

    def __enter__(self) -> BulletWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown may have torn pybullet down
            pass
