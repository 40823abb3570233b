"""Pieces kept across refreshes come out exactly as a fresh decomposition would give them."""

from __future__ import annotations

import numpy as np

from clapmpc.robot.model import RobotModel
from clapmpc.sim.env import TaskEnv
from clapmpc.sim.task_spec import find_family
from clapmpc.world.perceived import PerceivedWorld
from clapmpc.world.piece_memo import PieceMemo
from clapmpc.world.pieces import FreeSpace, components, decompose


def _observations(robot: RobotModel, family: str, seeds: tuple[int, ...]) -> list:
    return [TaskEnv(find_family(family), robot, 0, s).observe(cameras=True) for s in seeds]


def _pieces(world: PerceivedWorld) -> list[tuple[str, str, bytes]]:
    return [
        (o.name, repr(o.size), b"" if o.vertices is None else np.round(o.vertices, 9).tobytes())
        for o in world.obstacles(None)[0]
    ]


def test_a_kept_world_gives_the_pieces_of_a_fresh_one(panda: RobotModel) -> None:
    shown = _observations(panda, "put_in_bin", (0, 1)) + _observations(panda, "open_drawer", (0,))
    kept = PerceivedWorld(panda)
    for obs in [*shown, *shown]:  # the second round meets every component again
        kept.update(obs)
        fresh = PerceivedWorld(panda)
        fresh.update(obs)
        assert _pieces(kept) == _pieces(fresh)
    assert kept.memo.hits >= kept.memo.misses // 2 > 0


def test_a_component_seen_differently_is_decomposed_again(panda: RobotModel) -> None:
    """The bin's voxels and box are the same, but no camera says its hollow is empty: one hull then."""
    (obs,) = _observations(panda, "put_in_bin", (0,))
    world = PerceivedWorld(panda)
    world.update(obs)
    cfg = world.config.pieces
    space = FreeSpace(world.grid, world._occupied, obs.cameras)
    blind = FreeSpace(world.grid, world._occupied, {})
    memo = PieceMemo()
    split_any = False
    for comp in components(world._voxels, cfg.min_voxels):
        seen = memo.parts(comp, space, cfg)
        unseen = memo.parts(comp, blind, cfg)
        assert [p.tobytes() for p in seen] == [p.tobytes() for p in decompose(comp, space, cfg)]
        assert [p.tobytes() for p in unseen] == [p.tobytes() for p in decompose(comp, blind, cfg)]
        split_any |= len(seen) > len(unseen)
    assert split_any  # the bin: walls and a floor where the cameras see in, one block where none does
    hits = memo.hits
    assert memo.parts(comp, blind, cfg) is unseen and memo.hits == hits + 1
