"""The learned refiners at run time: valid, bounded refinements for any input, loaded from checkpoints."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from clapmpc.coarse.checkpoint import save_model
from clapmpc.coarse.refiner_diffusion import DiffusionRefinerNet
from clapmpc.coarse.refiner_inputs import REFINED_LABELS
from clapmpc.coarse.refiner_residual import ResidualRefinerNet
from clapmpc.errors import CheckpointError
from clapmpc.fine.refiner import APPROACH_LABELS, LocalObservation, Refinement, Refiner, RefinerInput, correction
from clapmpc.geometry.se3 import rotation_angle
from clapmpc.intent import Intent, Primitive
from clapmpc.observation import Camera
from clapmpc.policy.learned_refiners import DiffusionRefiner, ResidualRefiner, UnfilteredDiffusionRefiner
from clapmpc.policy.refiners import load_refiner
from clapmpc.robot.model import RobotModel
from tests.coarse.dense_demos import BLUE, RED, pose, render
from tests.coarse.refiner_batches import SMALL_DIFFUSION, SMALL_RESIDUAL

TARGET = np.array([0.5, 0.0, 0.02])


def test_the_coarse_table_of_refined_labels_is_the_fine_stages() -> None:
    assert {p.value: labels for p, labels in APPROACH_LABELS.items()} == REFINED_LABELS


def _perturbed(model: torch.nn.Module, scale: float) -> torch.nn.Module:
    torch.manual_seed(0)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * scale)
    return model.eval()


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("refiners")
    save_model(_perturbed(ResidualRefinerNet(SMALL_RESIDUAL), 0.5), folder)
    save_model(_perturbed(DiffusionRefinerNet(SMALL_DIFFUSION), 0.1), folder)
    return folder


def _inputs(width: float | None = 0.035) -> list[RefinerInput]:
    """A normal call, then an empty cloud without a wrist camera, NaN depth, and an odd TCP far away."""
    key = pose(TARGET, 0.3)
    tcp = pose(TARGET + np.array([0.0, 0.0, 0.1]), 0.2)
    intent = Intent(Primitive.GRASP, key, gripper_width=width, step_text="grasp the red block")
    scene = render(np.array([0.5, 0.0, 1.0]), [(TARGET + np.array([0.01, 0.0, 0.0]), RED)], 32, 60.0)
    cam = Camera(**scene)
    points = np.random.default_rng(0).uniform(-0.1, 0.1, (500, 3)) + TARGET
    colors = np.full((500, 3), 120, dtype=np.uint8)
    wrist = render(tcp[:3, 3] + np.array([0.0, 0.0, 0.1]), [(TARGET, BLUE)], 16, 15.0)
    nan_wrist = dict(wrist, depth=np.full_like(wrist["depth"], np.nan))
    far = pose(np.array([5.0, -3.0, 2.0]), 2.0)
    above = pose(TARGET + np.array([0.0, 0.0, 0.1]), 0.3)
    base = RefinerInput(intent, "pre-grasp", above, key, tcp, np.zeros(7), np.zeros(7), 0.08,
                        LocalObservation(points, colors, TARGET, Camera(**wrist)))  # fmt: skip
    return [
        base,
        dataclasses.replace(base, local=LocalObservation(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), TARGET)),
        dataclasses.replace(
            base,
            waypoint="grasp",
            waypoint_pose=key,
            local=LocalObservation(points, colors, TARGET, Camera(**nan_wrist)),
        ),
        dataclasses.replace(base, T_world_tcp=far, gripper=np.nan, local=None),
        dataclasses.replace(
            base, local=LocalObservation(np.full((3, 3), np.nan), np.zeros((3, 3), np.uint8), TARGET, cam)
        ),
    ]


def test_the_residual_refinement_is_valid_and_bounded_for_any_input(checkpoint: Path, panda: RobotModel) -> None:
    refiner = ResidualRefiner.load(checkpoint, panda)
    assert isinstance(refiner, Refiner) and refiner.rate_hz >= 10.0 and refiner.needs_local and "0.03" in repr(refiner)
    threads = torch.get_num_threads()
    moved = []
    for inp in _inputs() + _inputs(width=None):
        refiner.reset()  # each as the first call of an intent
        out = refiner.refine(inp)
        assert out is not None
        out.validate()
        assert out.poses.shape == (1, 4, 4)
        key = inp.key_pose
        new = correction(inp.waypoint_pose, out.poses[0]) @ key  # where the fine stage moves the key pose
        assert np.all(np.abs(new[:3, 3] - key[:3, 3]) <= 0.03 + 1e-9)
        assert rotation_angle(key[:3, :3].T @ new[:3, :3]) <= np.radians(10.0) + 1e-9
        assert np.allclose(new[:3, 2], key[:3, 2])  # the tool's axis (its tilt) is kept: a turn about z only
        if inp.intent.gripper_width is None or inp.waypoint != "grasp":
            assert np.isnan(out.gripper[0])  # the width is corrected only where the key pose closes to it
        else:
            assert abs(out.gripper[0] - 0.035) <= 0.01 + 1e-9
        moved.append(np.abs(new[:3, 3] - key[:3, 3]).max())
    assert max(moved) > 0.01  # the perturbed net does correct (and saturates at the bound)
    assert torch.get_num_threads() == threads
    bad = dataclasses.replace(_inputs()[0], key_pose=np.full((4, 4), np.nan))
    assert refiner.refine(bad) is None
    t0 = time.perf_counter()
    for _ in range(10):
        refiner.refine(_inputs()[0])
    assert (time.perf_counter() - t0) / 10 < 0.1  # well within a 10 Hz call


def test_the_diffusion_refinement_is_a_valid_chunk_for_any_input(checkpoint: Path, panda: RobotModel) -> None:
    refiner = DiffusionRefiner.load(checkpoint, panda)
    assert refiner.name == "diffusion" and refiner.rate_hz == 5.0 and isinstance(refiner, Refiner)
    for inp in _inputs():
        out = refiner.refine(inp)
        assert out is not None
        out.validate()
        assert out.poses.shape == (9, 4, 4) and out.spacing == 0.1 and out.collision  # 8 states, then the waypoint
        bound = refiner.model.config.clip * refiner.model.config.position_scale
        assert np.all(np.abs(out.poses[:-1, :3, 3] - inp.T_world_tcp[:3, 3]) <= bound + 1e-9)
        assert np.all((out.gripper[:-1] >= 0.0) & (out.gripper[:-1] <= 0.08)) and np.isnan(out.gripper[-1])
        assert np.allclose(out.poses[:-1, :3, 2], inp.T_world_tcp[:3, 2])  # turned about the world z only
        moved = correction(inp.waypoint_pose, out.poses[-1]) @ inp.key_pose
        assert np.linalg.norm(moved[:3, 3] - inp.key_pose[:3, 3]) < 0.05
    refiner.reset()
    a = refiner.refine(_inputs()[0])
    refiner.reset()
    b = refiner.refine(_inputs()[0])
    assert a is not None and b is not None and np.array_equal(a.poses, b.poses)  # seeded again at each reset


def test_the_unfiltered_ablation_and_the_registry(checkpoint: Path, panda: RobotModel) -> None:
    unfiltered = UnfilteredDiffusionRefiner.load(checkpoint, panda)
    assert unfiltered.name == "diffusion_unfiltered" and not unfiltered.collision
    out = unfiltered.refine(_inputs()[0])
    assert out is not None and not out.collision
    flagged = DiffusionRefiner.load(checkpoint, panda, collision=False)
    assert flagged.name == "diffusion_unfiltered"
    for name in ("residual", "diffusion", "diffusion_unfiltered"):
        assert load_refiner(name, str(checkpoint), panda).name == name


def test_missing_or_mismatched_checkpoints_are_refused(tmp_path: Path, panda: RobotModel) -> None:
    with pytest.raises(CheckpointError, match="no such checkpoint folder"):
        ResidualRefiner.load(tmp_path / "nothing", panda)
    with pytest.raises(CheckpointError, match=r"diffusion\.json: no checkpoint manifest"):
        DiffusionRefiner.load(tmp_path, panda)


def test_a_chunk_at_rest_near_the_key_pose_corrects_it(
    checkpoint: Path, panda: RobotModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    refiner = DiffusionRefiner.load(checkpoint, panda)
    inp = _inputs()[0]  # on the pre-grasp leg, 0.1 m above the key pose
    for rest, corrected in ((np.array([0.01, -0.005, 0.0]), True), (np.array([0.2, 0.0, 0.0]), False)):
        goal = inp.key_pose[:3, 3] + rest - inp.T_world_tcp[:3, 3]
        states = np.zeros((8, 5))
        states[:, :3] = np.minimum(np.arange(1, 9) / 5, 1.0)[:, None] * goal  # there after 0.5 s, then at rest
        states[:, 4] = 0.08
        monkeypatch.setattr(refiner.model, "sample", lambda cond, gen, s=states: torch.tensor(s)[None])
        out = refiner.refine(inp)
        assert out is not None
        out.validate()
        moved = correction(inp.waypoint_pose, out.poses[-1]) @ inp.key_pose
        expected = inp.key_pose[:3, 3] + (rest if corrected else 0.0)
        assert np.allclose(moved[:3, 3], expected, atol=1e-9)
        assert np.allclose(out.poses[4, :3, 3], inp.key_pose[:3, 3] + rest)


def _resting_at(refiner: DiffusionRefiner, inp: RefinerInput, rest: np.ndarray, mp: pytest.MonkeyPatch) -> Refinement:
    """The refinement of a chunk that comes to rest at ``rest`` [m] (world) after 0.5 s."""
    states = np.zeros((8, 5))
    states[:, :3] = np.minimum(np.arange(1, 9) / 5, 1.0)[:, None] * (rest - inp.T_world_tcp[:3, 3])
    mp.setattr(refiner.model, "sample", lambda cond, gen: torch.tensor(states)[None])
    out = refiner.refine(inp)
    assert out is not None
    out.validate()
    return out


def test_a_chunk_goes_no_farther_than_the_key_pose_along_the_approach(
    checkpoint: Path, panda: RobotModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Past a place or a handle along the approach, the hand or what it holds would be pressed into it."""
    refiner = DiffusionRefiner.load(checkpoint, panda)
    base = _inputs()[0]
    key = base.key_pose[:3, 3]
    # a place: 3 cm under the place pose is held at it; the rest's sideways move corrects the place
    place = dataclasses.replace(base.intent, primitive=Primitive.PLACE, gripper_width=None)
    inp = dataclasses.replace(base, intent=place, waypoint="place", waypoint_pose=base.key_pose)
    out = _resting_at(refiner, inp, key + np.array([0.01, 0.0, -0.03]), monkeypatch)
    assert out.poses[:, 2, 3].min() >= key[2] - 1e-9
    np.testing.assert_allclose(out.poses[-1, :3, 3], key + np.array([0.01, 0.0, 0.0]), atol=1e-9)
    # a pull (approach +x): on the leg before, a rest past the handle corrects it sideways only, never
    # deeper nor higher; on the last leg the chunk runs straight along the approach onto the handle
    a = np.array([1.0, 0.0, 0.0])
    pull = dataclasses.replace(base.intent, primitive=Primitive.PULL, gripper_width=None, approach=tuple(a))
    before = dataclasses.replace(base, intent=pull, waypoint="pre-grasp", waypoint_pose=base.waypoint_pose)
    out = _resting_at(refiner, before, key + np.array([0.03, 0.01, 0.02]), monkeypatch)
    assert ((out.poses[:-1, :3, 3] - key) @ a).max() <= 1e-9
    moved = correction(before.waypoint_pose, out.poses[-1]) @ before.key_pose
    np.testing.assert_allclose(moved[:3, 3], key + np.array([0.0, 0.01, 0.0]), atol=1e-9)
    last = dataclasses.replace(before, waypoint="grasp handle", waypoint_pose=base.key_pose)
    out = _resting_at(refiner, last, key + np.array([0.03, 0.01, 0.02]), monkeypatch)
    off_line = out.poses[:, :3, 3] - key
    off_line -= (off_line @ a)[:, None] * a
    assert np.abs(off_line).max() <= 1e-9 and ((out.poses[:, :3, 3] - key) @ a).max() <= 1e-9
    # a press runs straight down onto the button on its last leg, and may go on through its travel
    press = dataclasses.replace(base.intent, primitive=Primitive.PRESS, gripper_width=None)
    pushing = dataclasses.replace(base, intent=press, waypoint="press", waypoint_pose=base.key_pose)
    out = _resting_at(refiner, pushing, key + np.array([0.01, 0.01, -0.03]), monkeypatch)
    np.testing.assert_allclose(out.poses[:-1, :2, 3], np.repeat(key[None, :2], 8, axis=0), atol=1e-9)
    assert out.poses[:-1, 2, 3].min() < key[2] - 0.02
    # a grasp's chunk may go on (what lies past it is watched)
    grasp = dataclasses.replace(inp, intent=base.intent)
    free = _resting_at(refiner, grasp, key + np.array([0.01, 0.0, -0.03]), monkeypatch)
    assert free.poses[:-1, 2, 3].min() < key[2] - 0.02


def test_the_run_time_refiners_load_no_simulator_data_or_training_code() -> None:
    import subprocess
    import sys

    code = (
        "import sys, clapmpc.policy.learned_refiners; "
        "print(sorted(m for m in sys.modules if m.startswith(('clapmpc.sim', 'clapmpc.eval', 'clapmpc.data'))"
        " or m in ('clapmpc.coarse.train', 'clapmpc.coarse.refiner_data', 'clapmpc.coarse.refiner_samples')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_the_residual_holds_its_correction_on_the_final_leg(checkpoint: Path, panda: RobotModel) -> None:
    """Re-evaluated on the leg before the key pose; on the final leg the last correction holds."""
    refiner = ResidualRefiner.load(checkpoint, panda)
    approach, _, on_key, *_ = _inputs()
    refiner.reset()
    assert refiner.refine(approach) is not None and refiner.refine(approach) is not None  # closed loop on the approach
    assert refiner.refine(on_key) is None  # the final leg: the waypoints keep the last correction
    refiner.reset()  # a new intent that starts on its final leg gets one correction there
    assert refiner.refine(on_key) is not None and refiner.refine(on_key) is None


def test_the_residual_leaves_presses_pushes_and_pulls_to_the_qp(checkpoint: Path, panda: RobotModel) -> None:
    refiner = ResidualRefiner.load(checkpoint, panda)
    approach = _inputs()[0]
    for primitive in (Primitive.PRESS, Primitive.PULL, Primitive.PUSH):
        refiner.reset()
        intent = dataclasses.replace(approach.intent, primitive=primitive, direction=(1.0, 0.0, 0.0))
        assert refiner.refine(dataclasses.replace(approach, intent=intent)) is None
    refiner.reset()
    assert refiner.refine(approach) is not None  # a grasp is corrected
