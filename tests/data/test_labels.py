"""Labels from recorded demonstrations: heatmaps, masks, grasp maps, macro tokens."""

from __future__ import annotations

import math
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from clapmpc.data.grasp_labels import (
    MAX_WIDTH,
    decode_grasp,
    entity_ids,
    grasp_candidates,
    grasp_maps,
    grasp_width,
    is_square_footprint,
)
from clapmpc.data.keypoint_labels import grasp_yaw, gripper_closed_after, target_heatmaps, yaw_bin
from clapmpc.data.labels import CAMERA_MASKS, LabelMaker
from clapmpc.data.reader import KeyframeDataset, open_demos
from clapmpc.data.token_labels import (
    fit_token_codec,
    keyframe_steps,
    keyframe_tokens,
    macro_displacements,
    tcp_features,
    tcp_trajectory,
    token_labels,
)
from clapmpc.errors import DatasetError, PerceptionError
from clapmpc.eval.collect import collect
from clapmpc.geometry.projection import pixel_centers, pixel_to_world
from clapmpc.geometry.views import render_views
from clapmpc.geometry.workspace import DEFAULT_WORKSPACE
from clapmpc.schema import batch as K
from clapmpc.schema import demo as S


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # small ops on a shared 2-core machine
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("labels") / "put_on.h5"
    collect("put_on", "panda", "L1", 2, path)
    return path


@pytest.fixture(scope="module")
def dataset(demos: Path) -> KeyframeDataset:
    return KeyframeDataset(demos)


@pytest.fixture(scope="module")
def labelled(dataset: KeyframeDataset) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    maker = LabelMaker()
    return [(dataset[i], maker(dataset[i])) for i in range(len(dataset))]


def _episode_env(demos: Path, name: str) -> Any:
    from clapmpc.robot.model import RobotModel
    from clapmpc.sim.env import TaskEnv
    from clapmpc.sim.task_spec import find_family

    with open_demos(demos) as f:
        a = f[S.DATA][name].attrs
        return TaskEnv(find_family(str(a["task"])), RobotModel.from_name("panda"), int(a["variation"]), int(a["seed"]))


def test_labels_do_not_import_the_simulator() -> None:
    code = (
        "import sys, clapmpc.data.labels, clapmpc.data.token_labels; "
        "sys.exit(any(m.startswith('clapmpc.sim') for m in sys.modules))"
    )
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_keys_and_shapes(labelled: list[tuple[dict[str, Any], dict[str, Any]]]) -> None:
    item, lab = labelled[0]
    assert lab[K.VIEWS].shape == (3, 7, 96, 96) and lab[K.VALID].shape == (3, 96, 96)
    assert lab[K.HEATMAPS].shape == (3, 96, 96) and lab[K.TARGET_PIXELS].shape == (3, 2)
    assert lab[K.MASK].shape == (96, 96) and lab[K.GRASP].shape == (4, 96, 96) and lab[K.GRASP_WEIGHT].shape == (96, 96)
    assert lab[CAMERA_MASKS].shape == item["segmentation"].shape
    assert lab[K.VIEWS][:, 4:].abs().max() <= 1.0  # XYZ normalized to the box


def test_heatmap_peak_at_projected_target(labelled: list[tuple[dict[str, Any], dict[str, Any]]]) -> None:
    for item, lab in labelled:
        heat = lab[K.HEATMAPS]
        assert torch.allclose(heat.sum(dim=(-1, -2)), torch.ones(3), atol=1e-5)
        pixels = lab[K.TARGET_PIXELS]  # (3, 2) row, col
        for k in range(3):
            peak = divmod(int(heat[k].argmax()), 96)
            assert peak == (round(float(pixels[k, 0])), round(float(pixels[k, 1]))), (item["step_text"], k)
        # the pixels are where the target projects: back to the world
        back = pixel_to_world(pixels[0].flip(-1), torch.tensor(0.5), "top", DEFAULT_WORKSPACE)
        assert torch.allclose(back[:2], item["T_world_tcp"][:2, 3].float(), atol=1e-5)


def test_masks_match_the_object(demos: Path, dataset: KeyframeDataset, labelled: list[Any]) -> None:
    for i, (item, lab) in enumerate(labelled):
        ids = item["segments"][item["referred"]]
        assert torch.equal(lab[CAMERA_MASKS], torch.isin(item["segmentation"], torch.tensor(ids)))
        if item["primitive"] != "grasp":
            continue
        env = _episode_env(demos, dataset.index[i][0])  # the first key frame shows the initial placement
        name = item["referred"].split("/")[1]
        obj, T = env.task.scene.objects[name], env.object_pose(name)
        world = pixel_to_world(pixel_centers(96), torch.zeros(96, 96), "top", DEFAULT_WORKSPACE).numpy()
        local = (world[..., :2] - T[:2, 3]) @ T[:2, :2]
        footprint = (np.abs(local) <= np.asarray(obj.size[:2]) / 2).all(axis=-1)
        mask = lab[K.MASK].numpy() > 0.5
        iou = (mask & footprint).sum() / (mask | footprint).sum()
        assert iou > 0.6, iou  # 4 cm blocks on 1 cm pixels: a pixel holding any point of the block is in
        assert np.linalg.norm(world[mask][:, :2].mean(axis=0) - T[:2, 3]) < 0.01


def test_grasp_labels(labelled: list[tuple[dict[str, Any], dict[str, Any]]]) -> None:
    grasps = [(i, la) for i, la in labelled if i["primitive"] == "grasp"]
    assert grasps
    for item, lab in grasps:
        T = item["T_world_tcp"].numpy()
        yaw = grasp_yaw(T)
        maps, mask = lab[K.GRASP], lab[K.MASK]
        assert torch.equal(lab[K.GRASP_WEIGHT], mask)
        assert bool((maps[:, mask == 0] == 0).all())  # masked to the object
        on = mask > 0
        assert torch.allclose(maps[1][on] ** 2 + maps[2][on] ** 2, torch.ones(int(on.sum())), atol=1e-5)
        # the best pixel is the grasp centre's, with the executed angle (the double angle of yaw)
        row, col = divmod(int(maps[0].argmax()), 96)
        centre = lab[K.TARGET_PIXELS][0]
        assert abs(row - float(centre[0])) <= 1.0 and abs(col - float(centre[1])) <= 1.0
        assert maps[1, row, col].item() == pytest.approx(math.cos(2 * yaw), abs=1e-4)
        assert maps[2, row, col].item() == pytest.approx(math.sin(2 * yaw), abs=1e-4)
        # the blocks are square: the π/2 alternative is drawn too (the opposite double angle)
        assert (maps[1][on] * math.cos(2 * yaw) + maps[2][on] * math.sin(2 * yaw)).min() < -0.99
        assert lab[K.WIDTH].item() == pytest.approx(0.04, abs=0.006)  # the 4 cm block across the fingers
        assert maps[3][on].max().item() == pytest.approx(0.04 / MAX_WIDTH, abs=0.08)
        assert lab[K.YAW_BIN].item() == yaw_bin(yaw, 12) and lab[K.GRIPPER_CLOSED].item() == 1.0
        # decoding the maps gives the executed grasp back
        maker = LabelMaker()
        best = decode_grasp(maps, render_views(maker.cloud(item)))
        assert best["yaw"] == pytest.approx(yaw % math.pi, abs=1e-4) and best["width"] == pytest.approx(0.04, abs=0.006)
        assert np.linalg.norm(best["point"][:2] - T[:2, 3]) < 0.011  # the top face, a pixel from the centre


def test_non_grasp_steps(labelled: list[tuple[dict[str, Any], dict[str, Any]]]) -> None:
    places = [lab for item, lab in labelled if item["primitive"] == "place"]
    assert places
    for lab in places:
        assert lab[K.YAW_BIN].item() == K.IGNORE_INDEX and math.isnan(lab[K.WIDTH].item())
        assert not lab[K.GRASP].any() and not lab[K.GRASP_WEIGHT].any()
        assert lab[K.GRIPPER_CLOSED].item() == 0.0 and lab[K.MASK].sum() > 10  # the base it goes on


def test_grasp_maps_orientation() -> None:
    mask = torch.ones(96, 96, dtype=torch.bool)
    centre = (0.6, 0.0)
    maps, _ = grasp_maps(mask, centre, [0.0], [0.04])
    pixel = DEFAULT_WORKSPACE.extent[:2].mean().item() / 96
    row, col = divmod(int(maps[0].argmax()), 96)
    # yaw 0: pads along world x (rows), closing along world y (columns): the blob is long in rows
    along = maps[0, row + 3, col].item()
    across = maps[0, row, col + 3].item()
    assert along > 0.5 > 0.1 > across
    assert maps[1, row, col] == pytest.approx(1.0) and maps[2, row, col] == pytest.approx(0.0, abs=1e-6)
    assert maps[3, row, col] == pytest.approx(0.5)
    assert pixel == pytest.approx(0.01, abs=1e-3)


def test_symmetry_and_width_from_points() -> None:
    rng = np.random.default_rng(0)
    square = np.column_stack([rng.uniform(-0.02, 0.02, (500, 2)), np.full(500, 0.04)])
    oblong = np.column_stack([rng.uniform(-1, 1, (500, 2)) * [0.025, 0.015], np.full(500, 0.04)])
    assert is_square_footprint(square) and not is_square_footprint(oblong)
    assert grasp_candidates(0.3, True) == [0.3, 0.3 + math.pi / 2] and grasp_candidates(0.3, False) == [0.3]
    assert grasp_width(oblong, (0.0, 0.0), 0.0) == pytest.approx(0.03, abs=0.003)  # closing along y
    assert grasp_width(oblong, (0.0, 0.0), math.pi / 2) == pytest.approx(0.05, abs=0.003)
    assert math.isnan(grasp_width(np.zeros((0, 3)), (0.0, 0.0), 0.0))


def test_small_helpers() -> None:
    assert yaw_bin(0.0, 12) == 0 and yaw_bin(math.pi - 1e-9, 12) == 11 and yaw_bin(-0.1, 12) == 11
    assert yaw_bin(math.pi + 0.1, 12) == yaw_bin(0.1, 12)
    assert gripper_closed_after("grasp", 0.0) == 1.0 and gripper_closed_after("pull", 0.0) == 0.0
    assert gripper_closed_after("place", math.nan) == 0.0 and math.isnan(gripper_closed_after("reach", math.nan))
    assert entity_ids({"obj/a": [3, 4]}, "obj/a") == [3, 4] and entity_ids({}, "") == []
    with pytest.raises(PerceptionError, match="known: obj/a"):
        entity_ids({"obj/a": [3]}, "obj/b")
    with pytest.raises(PerceptionError, match="sigma"):
        target_heatmaps((0.5, 0.0, 0.1), sigma=0.0)
    outside = target_heatmaps((5.0, 5.0, 5.0))
    assert not outside.any() and not torch.isnan(outside).any()
    peak = target_heatmaps((0.5, 0.0, 0.1), normalize="peak")
    assert peak.amax(dim=(-1, -2)).min() > 0.8


def test_tcp_trajectory_and_keyframe_steps(demos: Path) -> None:
    from clapmpc.robot.model import RobotModel

    robot = RobotModel.from_name("panda")
    with open_demos(demos) as f:
        tr = tcp_trajectory(f, "demo_0")
        T = tr["T_world_tcp"]
        assert T.shape == (len(tr["t"]), 4, 4) and np.allclose(np.diff(tr["t"]), 1 / S.PROPRIO_HZ, atol=1e-3)
        assert np.allclose(T[10], robot.tcp_pose(tr["q"][10]))
        kf = f[S.DATA]["demo_0"][S.KEYFRAMES]
        kq = np.stack([kf[k][S.OBS]["q"][()] for k in sorted(kf, key=int)])
        steps = keyframe_steps(tr["q"], kq)
        assert np.all(np.diff(steps) > 0)
        for k, s in enumerate(steps):  # a key frame is where the trajectory passes its joints
            assert np.linalg.norm(tr["q"][s] - kq[k]) < 0.05
        with pytest.raises(DatasetError, match="proprio"):
            tcp_trajectory(f, "demo_99")


def test_macro_tokens(demos: Path, dataset: KeyframeDataset) -> None:
    codec = fit_token_codec(demos, bins=16, chunk=10, horizon=4)
    assert codec.dims == 4 and codec.names == ("dx", "dy", "dz", "dgripper")
    with open_demos(demos) as f:
        tr = tcp_trajectory(f, "demo_1")
    feats = tcp_features(tr["T_world_tcp"], tr["gripper"])
    values, valid = macro_displacements(feats, 10, 4)
    assert values.shape == (len(feats), 4, 4) and not valid[-1].any() and valid[0].all()
    assert np.allclose(values[5, 2], feats[5 + 30] - feats[5 + 20])
    tokens = token_labels(values, valid, codec)
    assert (tokens[~valid] == K.IGNORE_INDEX).all() and (tokens[valid] >= 0).all() and (tokens[valid] < 16).all()
    inside = valid & ((values >= codec.low) & (values <= codec.high)).all(axis=-1)
    error = np.abs(codec.decode(tokens[inside]) - values[inside])
    assert (error <= codec.bin_width / 2 + 1e-12).all()  # within half a bin
    per_keyframe = keyframe_tokens(demos, codec, chunk=10, horizon=4)
    assert set(per_keyframe) == set(dataset.index)
    assert all(t.shape == (4, 4) for t in per_keyframe.values())
    with pytest.raises(DatasetError, match="dimensions"):
        keyframe_tokens(demos, codec, chunk=10, horizon=4, gripper=False)
    with pytest.raises(DatasetError, match="chunk"):
        macro_displacements(feats, 0, 4)
