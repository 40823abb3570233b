"""Which link pairs a robot's self-collision check may skip, found as MoveIt's setup assistant does.

Adjacent links, and pairs that are never or always in contact over many random configurations
(and pairs in contact at home), are disabled.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from clapmpc.robot.pinocchio_model import build_pinocchio, colliding_link_pairs, link_of, set_collision_pairs
from clapmpc.robot.urdf import UrdfDoc

DEFAULT_SAMPLES = 1000


class CollisionSampler:
    """Self-collision statistics of a URDF over random configurations."""

    def __init__(self, doc: UrdfDoc):
        self.doc = doc
        self.model, self.geom = build_pinocchio(doc.to_string(), doc.source, np.eye(4))
        self.data = self.model.createData()
        self.links = [link_of(self.model, o) for o in self.geom.geometryObjects]
        set_collision_pairs(self.model, self.geom, ())  # every pair of shapes on different joints
        self.gdata = pin.GeometryData(self.geom)

    def adjacent_pairs(self) -> set[frozenset[str]]:
        """Links on parent/child joints (skipping joints that carry no geometry)."""
        with_geom = {o.parentJoint for o in self.geom.geometryObjects}
        links_of_joint: dict[int, set[str]] = {}
        for o, link in zip(self.geom.geometryObjects, self.links, strict=True):
            links_of_joint.setdefault(o.parentJoint, set()).add(link)
        out: set[frozenset[str]] = set()
        for jid in with_geom:
            parent = self.model.parents[jid] if jid > 0 else -1
            while parent > 0 and parent not in with_geom:
                parent = self.model.parents[parent]
            if parent < 0 or parent not in with_geom:
                continue
            for a in links_of_joint[jid]:
                for b in links_of_joint[parent]:
                    if a != b:
                        out.add(frozenset((a, b)))
        return out

    def colliding(self, q: np.ndarray) -> set[frozenset[str]]:
        return {frozenset(p) for p in colliding_link_pairs(self.model, self.data, self.geom, self.gdata, q)}

    def all_pairs(self) -> set[frozenset[str]]:
        return {frozenset((self.links[p.first], self.links[p.second])) for p in self.geom.collisionPairs}

    def random_q(self, rng: np.random.Generator) -> np.ndarray:
        lo, hi = self.model.lowerPositionLimit.copy(), self.model.upperPositionLimit.copy()
        lo = np.where(np.isfinite(lo), lo, -math.pi)
        hi = np.where(np.isfinite(hi), hi, math.pi)
        return rng.uniform(lo, hi)

    def q_from(self, values: dict[str, float]) -> np.ndarray:
        q = pin.neutral(self.model)
        for name, value in values.items():
            if self.model.existJointName(name):
                q[self.model.joints[self.model.getJointId(name)].idx_q] = value
        return q


def disabled_pairs_by_sampling(
    sampler: CollisionSampler, home_q: np.ndarray, samples: int = DEFAULT_SAMPLES, seed: int = 0
) -> list[tuple[str, str]]:
    """Adjacent pairs, pairs never or always in contact over ``samples`` configurations, and
    pairs in contact at home (MoveIt's 'Default')."""
    rng = np.random.default_rng(seed)
    pairs = sampler.all_pairs()
    counts = dict.fromkeys(pairs, 0)
    for _ in range(samples):
        for pair in sampler.colliding(sampler.random_q(rng)):
            counts[pair] += 1
    disabled = sampler.adjacent_pairs() & pairs
    disabled |= {p for p, n in counts.items() if n == 0 or n == samples}
    disabled |= sampler.colliding(home_q)
    return sorted(tuple(sorted(p)) for p in disabled)  # type: ignore[misc]
