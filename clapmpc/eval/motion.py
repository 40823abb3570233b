"""What the evaluator measures of the motion itself (privileged, for scoring only).

* ``jerk_rms``: RMS of the TCP's jerk [m/s³], from its position sampled at :data:`SAMPLE_HZ`;
* ``min_clearance_mm``: the smallest distance the fine stage saw between the robot and anything it
  was not allowed to touch [mm] (``None`` when nothing came within its influence distance);
* ``unintended_contacts``: how many unintended contacts started (see below);
* ``deepest_penetration_mm``: the deepest any of them went, ``−dist`` of MuJoCo's contact [mm] (0: none);
* ``largest_contact_force_n``: the largest normal force of any of them (``mujoco.mj_contactForce``) [N];
* ``penetrations_over_1mm``: how many of them went deeper than :data:`PENETRATION` (1 mm).

The evaluator judges contacts by itself, from the simulator's state; the intent's
``allowed_contacts`` play no part. At :data:`SAMPLE_HZ`:

* **Ours**: the robot's geoms and those of the objects it holds. An object (of the scene's
  objects) is *held* while the gripper is closed short of open (by more than :data:`OPEN_SLACK`)
  and every finger touches it; once held, it stays held while the gripper is so closed and one
  finger still touches it (a finger may lose touch for a moment; a released object is let go).
* **The target** of the active intent, decided when the intent first shows up, from its
  ``T_world_tcp``: the scene geom nearest (signed distance) to its position, if within
  :data:`TARGET_RADIUS` (:data:`PUSH_RADIUS` for a push, pull or press, whose TCP may stand off the
  surface it works: fingertips short of the TCP, a button's travel), with every geom of its *part*:
  the geom's body and those rigidly attached to it in the same entity (below the nearest body with a
  joint, or the entity's root body), e.g. a drawer's panels, handle and posts, but not its cabinet's
  shell nor the other drawers. A press allows the whole entity (a cap sinks into its base). A table
  or floor geom is a part of its own. For a place or a release the target is the support: the part
  nearest, within :data:`SUPPORT_RADIUS`, to where the held object's lowest point will be once its
  centre is where the target puts it (at the TCP's current offset), the held object excluded; the
  table when the place is on the table. No intent, or nothing near: no target.
* **An unintended contact** starts when a pair (one of ours, a geom not ours) starts touching
  (MuJoCo reports a contact between them and did not at the previous sample) and that geom is not
  of the target. It is counted once, whatever happens until the pair separates: its depth and
  force are followed while it lasts. A pair that started touching while allowed is not counted
  later (an object still on the table as the lift begins touched it before it was held; the
  fingers leave a released object under the next intent). So the table is unintended unless it is
  the target; contacts among our own geoms (self-contacts, the fingers on the held object) never
  count; the held object's contacts with the target count nowhere, with anything else they do,
  but for what it was picked up from (the part nearest below it, within :data:`PICKUP_RADIUS`, when
  it became held) while it is within :data:`PICKUP_ZONE` of where it was grasped (a squeezed object
  settles back on the table before the lift).

``penetrations_over_1mm`` is re-defined with this rule: the number of unintended contacts that went
deeper than 1 mm at some sample (once per contact; it used to count the robot's penetrations of what
the intent's ``allowed_contacts`` did not name). Contact forces are computed only for the contacts
that count.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from clapmpc.intent import Primitive
from clapmpc.sim.env import TaskEnv

SAMPLE_HZ = 50.0
PENETRATION = 0.001  # [m]
TARGET_RADIUS = 0.03  # [m] around an intent's target position: the geom there is its target
PUSH_RADIUS = 0.06  # [m] the same, for a push, a pull or a press
SUPPORT_RADIUS = 0.06  # [m] around where a placed object's bottom goes (released up to 3 cm above the support)
PICKUP_RADIUS = 0.01  # [m] below a grasped object's lowest point: what it was picked up from
PICKUP_ZONE = 0.02  # [m] a held object this close to where it was grasped may still touch what it was picked from
OPEN_SLACK = 0.003  # [m] a gripper closed by more than this short of open may hold something
_PLACING = (Primitive.PLACE, Primitive.RELEASE)
_PUSHING = (Primitive.PUSH, Primitive.PULL, Primitive.PRESS)


class MotionWatch:
    """Samples the TCP and the robot's contacts while an episode runs (see the module docstring)."""

    def __init__(self, env: TaskEnv):
        self.env = env
        m = env.model
        self.every = max(1, round(1.0 / (SAMPLE_HZ * env.dt)))
        self.tcp: list[np.ndarray] = []
        self.clearance = float("inf")
        self.unintended = 0
        self.deepest = 0.0  # [m]
        self.largest_force = 0.0  # [N]
        self.penetrations = 0
        self._robot = np.zeros(m.ngeom, dtype=bool)
        self._robot[env.segments().get("robot", [])] = True
        self._part, self._entity = _parts(m)
        collides = (m.geom_contype != 0) | (m.geom_conaffinity != 0)
        self._scene = np.flatnonzero(collides & ~self._robot)  # the geoms a target can be
        self._objects = [int(m.body(f"obj/{name}").id) for name in env.task.scene.objects]
        self._object_of_body = np.full(m.nbody, -1)
        self._object_of_body[self._objects] = np.arange(len(self._objects))
        self._object_of_geom = self._object_of_body[m.geom_bodyid]
        self._finger_of_body = np.full(m.nbody, -1)
        fingers = [] if env.robot.gripper is None else [env.robot.urdf.joints[j].child for j in env.robot.gripper.names]
        for k, name in enumerate(dict.fromkeys(fingers)):
            self._finger_of_body[_subtree(m, int(m.body(name).id))] = k
        self._fingers = len(dict.fromkeys(fingers))
        spec = env.robot.spec.gripper
        self._open = spec.open_width if spec is not None else 0.0
        self._held: set[int] = set()  # indices into self._objects
        self._held_geoms = np.zeros(m.ngeom, dtype=bool)
        self._pickup: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # held object → where it was grasped, from what
        self._intent: Any = None
        self._allowed = np.zeros(m.ngeom, dtype=bool)
        self._touching: set[int] = set()  # every touching pair's key (lower geom · ngeom + higher), at the last sample
        self._counted: set[int] = set()  # the keys of the unintended contacts still touching
        self._deep: set[int] = set()  # those of them already counted as penetrations
        self._force = np.zeros(6)

    def tick(self, ticks: int, action: Any) -> None:
        self.clearance = min(self.clearance, float(action.min_distance))
        if ticks % self.every:
            return
        self.tcp.append(self.env.sim.tcp_pose()[:3, 3].copy())
        geom = self.env.sim.data.contact.geom.reshape(-1, 2)  # of this tick's ncon contacts
        self._update_held(geom)
        if action.intent is not self._intent:
            self._intent = action.intent
            self._allowed = self._target(action.intent)
        n = self.env.model.ngeom
        keys: list[int] = (geom.min(axis=1).astype(np.int64) * n + geom.max(axis=1)).tolist()
        now = set(keys)  # (a few dozen contacts: sets of ints beat numpy's set routines here)
        started = self._onsets(geom, keys)
        self.unintended += len(started)
        self._counted = (self._counted & now) | started
        self._deep &= now
        self._touching = now
        if self._counted:
            self._measure(keys)

    def _onsets(self, geom: np.ndarray, keys: list[int]) -> set[int]:
        """The keys of the pairs (one of ours, one not) that start touching now and are unintended."""
        mine = self._robot[geom] | self._held_geoms[geom]
        other = np.where(mine[:, 0], geom[:, 1], geom[:, 0])
        new = np.fromiter((k not in self._touching for k in keys), dtype=bool, count=len(keys))
        starts = (mine[:, 0] != mine[:, 1]) & new & ~self._allowed[other]
        if self._pickup and starts.any():
            ours = self._object_of_geom[np.where(mine[:, 0], geom[:, 0], geom[:, 1])]
            xpos = self.env.sim.data.xpos
            for o, (at, support) in self._pickup.items():
                if np.linalg.norm(xpos[self._objects[o]] - at) < PICKUP_ZONE:
                    starts &= ~((ours == o) & support[other])
        return {keys[i] for i in np.flatnonzero(starts).tolist()}

    def _measure(self, keys: list[int]) -> None:
        """Depth, penetrations and normal force of the counted contacts (their forces alone are computed)."""
        data = self.env.sim.data
        contact = data.contact
        counted = [i for i, k in enumerate(keys) if k in self._counted]
        depth = (-contact.dist[counted]).tolist()
        self.deepest = max(self.deepest, *depth)
        deep = {keys[i] for i, d in zip(counted, depth, strict=True) if d > PENETRATION}
        self.penetrations += len(deep - self._deep)
        self._deep |= deep
        for i in counted:
            if contact.efc_address[i] >= 0:  # an active constraint: it has a force
                mujoco.mj_contactForce(self.env.model, data, i, self._force)
                self.largest_force = max(self.largest_force, float(self._force[0]))

    def _update_held(self, geom: np.ndarray) -> None:
        """Which objects the gripper holds now (see the module docstring)."""
        env = self.env
        held: set[int] = set()
        if self._fingers and env.gripper_width() < self._open - OPEN_SLACK:
            body = env.model.geom_bodyid[geom]
            finger, obj = self._finger_of_body[body], self._object_of_body[body]
            f = np.concatenate([finger[:, 0], finger[:, 1]])
            o = np.concatenate([obj[:, 1], obj[:, 0]])  # what each finger geom touches
            ok = (f >= 0) & (o >= 0)
            touched = set(zip(o[ok].tolist(), f[ok].tolist(), strict=True))  # (object, finger)
            objects = {k for k, _ in touched}
            held = {k for k in objects if sum(1 for kk, _ in touched if kk == k) == self._fingers}
            held |= self._held & objects
        if held == self._held:
            return
        for o in held - self._held:  # what it stands on, found before it joins ours
            self._pickup[o] = (env.sim.data.xpos[self._objects[o]].copy(), self._support(o, PICKUP_RADIUS))
        for o in self._held - held:
            self._pickup.pop(o, None)
        self._held = held
        self._held_geoms = np.isin(env.model.geom_bodyid, [self._objects[o] for o in held])

    def _target(self, intent: Any) -> np.ndarray:
        """The geoms of the intent's target (see the module docstring), as a mask over the model's geoms."""
        allowed = np.zeros(self.env.model.ngeom, dtype=bool)
        if intent is None:
            return allowed
        point = np.asarray(intent.T_world_tcp, dtype=float)[:3, 3]
        radius = PUSH_RADIUS if intent.primitive in _PUSHING else TARGET_RADIUS
        if intent.primitive in _PLACING:
            held = self._nearest_held()
            if held is not None:
                tcp = self.env.sim.tcp_pose()[:3, 3]
                point = point + self._lowest(held) - tcp  # where its lowest point goes
            radius = SUPPORT_RADIUS
        return self._near(point, radius, whole=intent.primitive is Primitive.PRESS)

    def _near(self, point: np.ndarray, radius: float, whole: bool = False, besides: int = -1) -> np.ndarray:
        """The part (the entity if ``whole``) nearest ``point``, if within ``radius``, as a mask.

        Ours are left out, and so is object ``besides``.
        """
        skip = self._held_geoms | (self._object_of_geom == besides) if besides >= 0 else self._held_geoms
        candidates = self._scene[~skip[self._scene]]
        if not len(candidates):
            return np.zeros(self.env.model.ngeom, dtype=bool)
        d = _signed_distance(self.env.model, self.env.sim.data, candidates, point)
        if d.min() > radius:
            return np.zeros(self.env.model.ngeom, dtype=bool)
        key = self._entity if whole else self._part
        return key == key[int(candidates[int(np.argmin(d))])]

    def _support(self, o: int, radius: float) -> np.ndarray:
        """The part object ``o`` stands on (nearest its lowest point, within ``radius``), as a mask."""
        return self._near(self._lowest(o), radius, besides=o)

    def _nearest_held(self) -> int | None:
        if not self._held:
            return None
        tcp, xpos = self.env.sim.tcp_pose()[:3, 3], self.env.sim.data.xpos
        return min(self._held, key=lambda k: float(np.linalg.norm(xpos[self._objects[k]] - tcp)))

    def _lowest(self, o: int) -> np.ndarray:
        """Below object ``o``'s centre, at the height of its lowest point [m] (from its geoms' boxes)."""
        m, data = self.env.model, self.env.sim.data
        body = self._objects[o]
        geoms = np.flatnonzero(m.geom_bodyid == body)
        R = data.geom_xmat[geoms].reshape(-1, 3, 3)
        center = data.geom_xpos[geoms] + np.einsum("gij,gj->gi", R, m.geom_aabb[geoms, :3])
        half = np.einsum("gj,gj->g", np.abs(R[:, 2, :]), m.geom_aabb[geoms, 3:])
        return np.array([*data.xpos[body][:2], float(np.min(center[:, 2] - half))])

    def metrics(self) -> dict[str, Any]:
        p = np.asarray(self.tcp, dtype=float)
        dt = self.every * self.env.dt
        jerk = np.diff(p, n=3, axis=0) / dt**3 if len(p) > 3 else np.zeros((0, 3))
        return {
            "jerk_rms": round(float(np.sqrt(np.mean(np.sum(jerk**2, axis=1)))), 3) if len(jerk) else 0.0,
            "min_clearance_mm": round(1e3 * self.clearance, 2) if np.isfinite(self.clearance) else None,
            "penetrations_over_1mm": self.penetrations,
            "unintended_contacts": self.unintended,
            "deepest_penetration_mm": round(1e3 * self.deepest, 2),
            "largest_contact_force_n": round(self.largest_force, 2),
        }

    def path(self) -> np.ndarray:
        """(T, 3) TCP positions at :data:`SAMPLE_HZ` [m]."""
        return np.asarray(self.tcp, dtype=float).reshape(-1, 3)


def _subtree(m: mujoco.MjModel, root: int) -> list[int]:
    """``root`` and every body below it."""
    out = [root]
    for b in range(root + 1, m.nbody):  # MuJoCo numbers a body after its parent
        if int(m.body_parentid[b]) in out:
            out.append(b)
    return out


def _parts(m: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """Per geom, the key of its part and of its entity (see the module docstring).

    A part is keyed by the nearest body (from the geom's up) with a joint or whose parent is the
    world, an entity by its body below the world; a geom of the world body is both of its own.
    """
    part = np.empty(m.ngeom, dtype=np.int64)
    entity = np.empty(m.ngeom, dtype=np.int64)
    for g in range(m.ngeom):
        b = int(m.geom_bodyid[g])
        if b == 0:
            part[g] = entity[g] = m.nbody + g
            continue
        moving = b
        while m.body_jntnum[moving] == 0 and m.body_parentid[moving] != 0:
            moving = int(m.body_parentid[moving])
        root = b
        while m.body_parentid[root] != 0:
            root = int(m.body_parentid[root])
        part[g], entity[g] = moving, root
    return part, entity


def _signed_distance(m: mujoco.MjModel, data: mujoco.MjData, geoms: np.ndarray, point: np.ndarray) -> np.ndarray:
    """(G,) signed distance [m] of ``point`` to each geom (negative inside): exact for boxes, spheres,
    capsules, cylinders and planes, from the bounding sphere for the others."""
    R = data.geom_xmat[geoms].reshape(-1, 3, 3)
    p = np.einsum("gji,gj->gi", R, point - data.geom_xpos[geoms])  # the point in each geom's frame
    s, kind = m.geom_size[geoms], m.geom_type[geoms]
    G = mujoco.mjtGeom

    def rounded(q: np.ndarray) -> np.ndarray:  # SDF of a box-like shape, from the per-axis excess q
        return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)

    box = rounded(np.abs(p) - s)
    sphere = np.linalg.norm(p, axis=1) - s[:, 0]
    axis = np.zeros_like(p)
    axis[:, 2] = np.clip(p[:, 2], -s[:, 1], s[:, 1])
    capsule = np.linalg.norm(p - axis, axis=1) - s[:, 0]
    cylinder = rounded(np.column_stack([np.hypot(p[:, 0], p[:, 1]) - s[:, 0], np.abs(p[:, 2]) - s[:, 1]]))
    other = np.linalg.norm(p, axis=1) - m.geom_rbound[geoms]
    return np.select(
        [kind == G.mjGEOM_BOX, kind == G.mjGEOM_SPHERE, kind == G.mjGEOM_CAPSULE, kind == G.mjGEOM_CYLINDER,
         kind == G.mjGEOM_PLANE],
        [box, sphere, capsule, cylinder, p[:, 2]],
        other,
    )  # fmt: skip
