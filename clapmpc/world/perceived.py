"""``PerceivedWorld``: the collision world a robot builds from its own cameras.

    fixed cameras ──fuse──► cloud ──crop to the workspace, drop the table top, self-filter──► points
        ──voxels (``resolution``)──► convex pieces (:mod:`clapmpc.world.pieces`), grown by ``inflation``
        + the cell's calibrated fixtures (:mod:`clapmpc.world.calibration`) ──► obstacles for the QP

Only the table top and the robot's mount are given (calibrated); blocks, bins, buttons, cabinets,
drawers and doors come from the cloud. The world is rebuilt from the cameras at every planning
tick (:meth:`PerceivedWorld.update`), and refreshed in between where the wrist camera looks, within
the policy's rate (:meth:`PerceivedWorld.update_wrist`, :mod:`clapmpc.world.wrist`).

Contacts are allowed by geometry, not by names: the voxels inside the intent's *target region*
(a box around its target, sized by the primitive; :func:`target_region`) become their own pieces,
``perceived/target<k>``, which the fingers (and what they hold) may touch; everything else is
``perceived/scene<k>``. After a grasp, the piece the fingers closed on becomes part of the hand
(:meth:`PerceivedWorld.grasp`): its points at grasp time, in the TCP frame, move with the TCP, are
kept out of later clouds, and are carried by the fine stage's collision model as a robot geometry.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from clapmpc.errors import PerceptionError
from clapmpc.fine.obstacles import Obstacle
from clapmpc.geometry.backprojection import camera_points
from clapmpc.intent import Intent, Primitive
from clapmpc.observation import Camera, Observation
from clapmpc.robot.model import RobotModel
from clapmpc.world.calibration import CellSpec, load_cell
from clapmpc.world.pieces import FreeSpace, PieceConfig, VoxelGrid, components, decompose, hull_vertices
from clapmpc.world.self_filter import Polytope, SelfFilter
from clapmpc.world.wrist import WristConfig, seen_through

TARGET_PREFIX = "perceived/target"
SCENE_PREFIX = "perceived/scene"
HELD = "held"

# half extents of the target region by primitive [m]: what the fingers may touch around the target
REGION_HALF: dict[Primitive, tuple[float, float, float]] = {
    Primitive.GRASP: (0.05, 0.05, 0.06),
    Primitive.PLACE: (0.06, 0.06, 0.08),
    Primitive.RELEASE: (0.06, 0.06, 0.08),
    Primitive.PRESS: (0.04, 0.04, 0.05),
}
# a place touches the support under what the hand holds: its box stops this far below the TCP [m], so a wall that
# rises beside the hand (a bin's, a drawer's) stays an obstacle to the fingers and to what they hold
PLACE_TOP = 0.01
# a push or a pull works on a front (a drawer's, a door's): the hand spans it across the approach
FRONT_ALONG, FRONT_ACROSS = 0.07, 0.15  # [m] half extents along the approach and across it


@dataclass(frozen=True)
class Region:
    """An axis-aligned box in the world [m]."""

    lo: np.ndarray
    hi: np.ndarray

    def contains(self, points: np.ndarray) -> np.ndarray:
        return np.all((points >= self.lo) & (points <= self.hi), axis=1)

    def meets(self, points: np.ndarray, margin: float) -> bool:
        """Does the box of ``points``, grown by ``margin``, overlap this one?"""
        return bool(np.all(points.min(0) - margin <= self.hi) and np.all(points.max(0) + margin >= self.lo))


def sides_of(points: np.ndarray, region: Region) -> np.ndarray:
    """For points outside ``region``, the side of it each lies farthest beyond (0–2: below lo along x, y, z;
    3–5: above hi): the points of one side lie in its open half-space, and so does their hull."""
    return np.argmax(np.concatenate((region.lo - points, points - region.hi), axis=1), axis=1)


def target_region(intent: Intent) -> Region | None:
    """The box the fingers may touch things in, for ``intent`` (None: a move that touches nothing).

    Centred on the target, sized by the primitive (:data:`REGION_HALF`); a place's box
    stops :data:`PLACE_TOP` below the target, where the support under what it holds lies; a
    push's or a pull's box is shallow along its approach and wide across it (the hand spans the
    front it works on: :data:`FRONT_ALONG`, :data:`FRONT_ACROSS`), and covers its whole travel.
    """
    if intent.primitive in (Primitive.PUSH, Primitive.PULL):
        approach = np.abs(np.asarray(intent.approach, dtype=float))
        h = FRONT_ACROSS - (FRONT_ACROSS - FRONT_ALONG) * approach / max(float(np.linalg.norm(approach)), 1e-9)
    elif intent.primitive in REGION_HALF:
        h = np.asarray(REGION_HALF[intent.primitive])
    else:
        return None
    start = np.asarray(intent.T_world_tcp, dtype=float)[:3, 3]
    end = start + np.asarray(intent.direction, dtype=float) * float(intent.distance)
    lo, hi = np.minimum(start, end) - h, np.maximum(start, end) + h
    if intent.primitive is Primitive.PLACE:  # (a release opens the fingers around what they hold: all of it)
        hi[2] = start[2] - PLACE_TOP
    return Region(lo, hi)


@dataclass(frozen=True)
class WorldConfig:
    """Settings of the perceived world.

    Attributes:
        resolution: voxel side [m]; a perceived surface is off by at most about one voxel.
        inflation: every piece is grown by this beyond its voxels' cubes [m] (depth noise,
            the unseen rear of an object); the QP keeps its own safety distance on top.
        held_inflation: the same for a held object [m].
        self_margin: points this close to the robot's links count as the robot [m].
        table_clearance: points lower than this above the calibrated table top are the table [m].
        held_reach: a grasped piece lies this close to the TCP [m].
        lo, hi: the workspace the cloud is cropped to (world frame) [m]; the coarse stage's
            (:data:`clapmpc.geometry.workspace.DEFAULT_WORKSPACE`) by default.
        pieces: how far the convex decomposition goes.
        wrist: how the wrist camera refreshes the world between planning ticks.
    """

    resolution: float = 0.01
    inflation: float = 0.005
    held_inflation: float = 0.002
    self_margin: float = 0.015
    table_clearance: float = 0.008
    held_reach: float = 0.06
    lo: tuple[float, float, float] = (0.12, -0.48, -0.02)
    hi: tuple[float, float, float] = (1.08, 0.48, 0.54)
    pieces: PieceConfig = field(default_factory=PieceConfig)
    wrist: WristConfig = field(default_factory=WristConfig)

    def __post_init__(self) -> None:
        for name in ("resolution", "held_reach"):
            if not getattr(self, name) > 0:
                raise PerceptionError(f"WorldConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("inflation", "held_inflation", "self_margin", "table_clearance"):
            if not getattr(self, name) >= 0:
                raise PerceptionError(f"WorldConfig.{name} must be ≥ 0, got {getattr(self, name)}")


def fused_cloud(
    obs: Observation, lo: tuple[float, ...] | None = None, hi: tuple[float, ...] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The fixed cameras' fused cloud inside the box ``lo``–``hi`` (default: the workspace).

    Returns world points [m] and their colours (uint8); pixels of unknown or non-finite depth are left out.
    """
    from clapmpc.geometry.pointcloud import fuse_cameras
    from clapmpc.geometry.workspace import DEFAULT_WORKSPACE, Workspace

    if not obs.cameras:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.uint8)
    box = DEFAULT_WORKSPACE if lo is None or hi is None else Workspace(lo, hi)
    cloud = fuse_cameras(obs.cameras, box)
    valid = cloud.valid[0].numpy()
    xyz = cloud.xyz[0].numpy()[valid].astype(float)
    rgb = (cloud.rgb[0].numpy()[valid] * 255).round().astype(np.uint8)
    finite = np.all(np.isfinite(xyz), axis=1)
    return xyz[finite], rgb[finite]


def world_points(obs: Observation, lo: tuple[float, ...], hi: tuple[float, ...]) -> np.ndarray:
    """The fixed cameras' points [m] inside the box ``lo``–``hi``: :func:`fused_cloud` without colours."""
    if not obs.cameras:
        return np.zeros((0, 3))
    box = (np.asarray(lo, dtype=np.float32), np.asarray(hi, dtype=np.float32))
    return np.concatenate([camera_points(c.depth, c.K, c.T_world_cam, box=box) for _, c in sorted(obs.cameras.items())])


class PerceivedWorld:
    """See the module docstring.

    Args:
        robot: the robot (its links are removed from the cloud).
        cell: the calibrated fixtures (default: the project's tabletop cell).
        config: resolution, inflation and the rest.
    """

    def __init__(self, robot: RobotModel, cell: CellSpec | None = None, config: WorldConfig | None = None):
        self.robot = robot
        self.cell = cell or load_cell()
        self.config = config = config or WorldConfig()
        self.grid = VoxelGrid(np.asarray(config.lo, float), np.asarray(config.hi, float), config.resolution)
        self.fixtures = self.cell.fixtures()
        self._filter = SelfFilter(robot, config.self_margin)
        self.update_ms: list[float] = []  # wall time of every update + build [ms]
        self.wrist_ms: list[float] = []  # wall time of every wrist refresh (its build included) [ms]
        self.reset()

    def reset(self) -> None:
        """Forget the cloud and any held object."""
        self.points = np.zeros((0, 3))  # the occupied voxels' centres [m]
        self._space: FreeSpace | None = None
        self._cameras: dict[str, Camera] = {}  # the views the free space comes from
        self._memo: dict[bytes, list[np.ndarray]] = {}  # a component's parts (hull vertices), since the last update
        self._voxels = np.zeros((0, 3), dtype=np.int64)
        self._occupied = np.zeros(self.grid.shape, dtype=bool)
        self.held: Obstacle | None = None  # vertices in the TCP frame (T_world_obstacle: identity)
        self._held_poly: Polytope | None = None
        self._built: tuple[int, Region | None] | None = None
        self._version = 0
        self._pieces: tuple[list[Obstacle], tuple[str, ...]] = (list(self.fixtures), ())

    # -- at planning ticks -----------------------------------------------------------------
    def update(self, obs: Observation) -> None:
        """Rebuild the cloud from the fixed cameras of ``obs`` (captured at ``obs.q``).

        An observation without usable points (no cameras, all depth unknown or outside the
        workspace) leaves a world of the fixtures only.
        """
        t0 = time.perf_counter()
        cfg = self.config
        xyz = world_points(obs, cfg.lo, cfg.hi)
        voxels = self._own_voxels_gone(self._scene_voxels(xyz), obs.q, obs.gripper)
        self._cameras = dict(obs.cameras)
        self._set_voxels(voxels)
        self._memo = {}
        self.update_ms.append((time.perf_counter() - t0) * 1e3)

    def update_wrist(
        self, camera: Camera, q: np.ndarray, gripper: float, intent: Intent | None
    ) -> tuple[list[Obstacle], tuple[str, ...]] | None:
        """Refresh the world where the wrist camera (captured at ``q``, ``gripper``) looks.

        Adds the voxels it sees (within ``wrist.see_range``, and farther than ``wrist.near`` from the
        TCP; the robot and what it holds left out) and clears those it sees through
        (:func:`~clapmpc.world.wrist.seen_through`). Components it changed no voxel of keep their
        pieces. Returns the world for ``intent`` as :meth:`obstacles` does when it changed, else
        None. Its time (the build included) is kept in :attr:`wrist_ms`.
        """
        t0 = time.perf_counter()
        cfg = self.config
        box = (np.asarray(cfg.lo, dtype=np.float32), np.asarray(cfg.hi, dtype=np.float32))
        xyz = camera_points(camera.depth, camera.K, camera.T_world_cam, far=cfg.wrist.see_range, box=box, cache=False)
        seen = self._own_voxels_gone(self._scene_voxels(xyz), q, gripper)
        tcp = self.robot.tcp_pose(np.asarray(q, dtype=float), gripper)[:3, 3]
        seen = seen[np.linalg.norm(self.grid.centers(seen) - tcp, axis=1) > cfg.wrist.near]
        old = self._voxels
        through = seen_through(self.grid.centers(old), camera, cfg.resolution, cfg.wrist.clear_range)
        world = None
        if bool(through.any()) or not bool(self._occupied[tuple(seen.T)].all()):
            occupied = self._occupied.copy()
            occupied[tuple(old[through].T)] = False
            occupied[tuple(seen.T)] = True
            self._cameras["wrist"] = camera
            self._set_voxels(np.argwhere(occupied), occupied)
            world = self._build(intent)
        self.wrist_ms.append((time.perf_counter() - t0) * 1e3)
        return world

    def _scene_voxels(self, xyz: np.ndarray) -> np.ndarray:
        """The voxels of cropped world points above the calibrated table top."""
        return self.grid.voxels(xyz[xyz[:, 2] > self.cell.table_top + self.config.table_clearance])

    def _own_voxels_gone(self, voxels: np.ndarray, q_arm: np.ndarray, gripper: float) -> np.ndarray:
        """``voxels`` without the robot's own at ``q_arm`` (the margin covers a voxel's half diagonal) and
        what it holds."""
        if not len(voxels):
            return voxels
        q = np.asarray(q_arm, dtype=float)
        if not np.all(np.isfinite(q)):
            raise PerceptionError(f"the cloud's joint positions are not finite: {q.tolist()}")
        attached = []
        if self._held_poly is not None:
            attached.append((self.robot.tcp_pose(q, gripper), self._held_poly))
        return voxels[self._filter.keep(self.grid.centers(voxels), q, gripper, attached)]

    def _set_voxels(self, voxels: np.ndarray, occupied: np.ndarray | None = None) -> None:
        """The world's voxels from now on (``occupied``: their occupancy grid, when the caller has it)."""
        self._voxels = voxels
        self.points = self.grid.centers(voxels)
        self._occupied = self.grid.occupancy(voxels) if occupied is None else occupied
        self._space = FreeSpace(self.grid, self._occupied, self._cameras)
        self._version += 1
        self._built = None

    def obstacles(self, intent: Intent | None) -> tuple[list[Obstacle], tuple[str, ...]]:
        """The world for ``intent``: fixtures + pieces, and the names of the pieces it may touch."""
        region = None if intent is None else target_region(intent)
        if self._built is not None and self._built[0] == self._version and _same(self._built[1], region):
            return self._pieces
        t0 = time.perf_counter()
        world = self._build(intent)
        self.update_ms.append((time.perf_counter() - t0) * 1e3)
        return world

    def _build(self, intent: Intent | None) -> tuple[list[Obstacle], tuple[str, ...]]:
        region = None if intent is None else target_region(intent)
        idx = self._voxels
        inside = np.zeros(len(idx), dtype=bool)
        if region is not None and len(idx):
            inside = region.contains(self.grid.centers(idx))
        out, allowed = list(self.fixtures), []
        for prefix, mask, around in ((TARGET_PREFIX, inside, None), (SCENE_PREFIX, ~inside, region)):
            for k, vertices in enumerate(self._parts(idx[mask], around)):
                out.append(Obstacle.from_points(f"{prefix}{k}", vertices))
                if prefix == TARGET_PREFIX:
                    allowed.append(out[-1].name)
        self._pieces = (out, tuple(allowed))
        self._built = (self._version, region)
        return self._pieces

    def _parts(self, voxels: np.ndarray, around: Region | None = None) -> list[np.ndarray]:
        """The hull vertices (grown by ``inflation``) of the convex parts of the voxels' components, none of whose
        hulls reaches across the box ``around`` (a component seen before since the last update is not redone).

        The voxels lie outside ``around``; a component whose box meets it (a cabinet front with a
        handle's target region cut out of it) is first cut into the sides of the box it lies on
        (:func:`sides_of`), so that no hull of it spans the region where the fingers may touch.
        """
        cfg = self.config.pieces
        out: list[np.ndarray] = []
        for comp in components(voxels, cfg.min_voxels):
            key = np.ascontiguousarray(comp[np.lexsort(comp.T[::-1])]).tobytes()
            centers = self.grid.centers(comp)
            cut = around if around is not None and around.meets(centers, self.grid.resolution) else None
            if cut is not None:
                key += np.concatenate((cut.lo, cut.hi)).tobytes()
            if key not in self._memo:
                assert self._space is not None
                groups = [comp]
                if cut is not None:  # every voxel of the component stays, in the side it lies on
                    side = sides_of(centers, cut)
                    groups = [c for k in np.unique(side) for c in components(comp[side == k], 1)]
                grow = self.config.inflation
                parts = [p for g in groups for p in decompose(g, self._space, cfg)]
                self._memo[key] = [hull_vertices(p.voxels, self.grid, grow, p.hull_centers) for p in parts]
            out += self._memo[key]
        return out

    # -- grasps ------------------------------------------------------------------------------
    def grasp(self, intent: Intent, T_world_tcp: np.ndarray) -> Obstacle | None:
        """The fingers closed on something for ``intent``: make its piece part of the hand.

        The voxels inside the grasp's target region that are connected to the voxel nearest the
        TCP (within ``held_reach``) are the held object. Returns it (vertices in the TCP frame),
        or None when nothing lies that close.
        """
        region = target_region(intent)
        idx = self._voxels
        if region is None or not len(idx):
            return None
        idx = idx[region.contains(self.grid.centers(idx))]
        T = np.asarray(T_world_tcp, dtype=float)
        best: tuple[float, np.ndarray] | None = None
        for comp in components(idx, 1):
            d = float(np.linalg.norm(self.grid.centers(comp) - T[:3, 3], axis=1).min())
            if d <= self.config.held_reach and (best is None or d < best[0]):
                best = (d, comp)
        if best is None:
            return None
        world = hull_vertices(best[1], self.grid, self.config.held_inflation)
        local = (world - T[:3, 3]) @ T[:3, :3]
        self.held = Obstacle(HELD, "convex", (), np.eye(4), local)
        self._held_poly = Polytope.hull(local, self.config.self_margin)
        # what the hand now holds is no longer part of the scene
        self._occupied[tuple(best[1].T)] = False
        self._voxels = np.argwhere(self._occupied)
        self._version += 1
        return self.held

    def release(self) -> None:
        """The fingers opened: the hand holds nothing."""
        self.held, self._held_poly = None, None

    def __repr__(self) -> str:
        return (
            f"PerceivedWorld(robot={self.robot.name!r}, cell={self.cell.name!r}, "
            f"resolution={self.config.resolution}, inflation={self.config.inflation})"
        )


def _same(a: Region | None, b: Region | None) -> bool:
    if a is None or b is None:
        return a is b
    return bool(np.array_equal(a.lo, b.lo) and np.array_equal(a.hi, b.hi))
