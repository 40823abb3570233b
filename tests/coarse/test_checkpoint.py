"""Checkpoints: exact round trips of every head, and every way a checkpoint can be wrong."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch
from torch import nn

from clapmpc.coarse.checkpoint import FORMAT_VERSION, load_model, read_manifest, save_model
from clapmpc.coarse.keypoint import KeypointModel
from clapmpc.coarse.macro_tokens import MacroTokenModel
from clapmpc.coarse.mask_grasp import MaskGraspModel
from clapmpc.errors import CheckpointError
from clapmpc.schema import batch as K
from tests.coarse import test_keypoint, test_macro_tokens, test_mask_grasp
from tests.coarse.synthetic_views import (
    scenes,
    single_thread,  # noqa: F401 (autouse fixture)
)

MODELS = {
    "keypoint": lambda: KeypointModel(test_keypoint.SMALL),
    "mask": lambda: MaskGraspModel(test_mask_grasp.SMALL),
    "tokens": lambda: MacroTokenModel(test_macro_tokens.SMALL),
}


@pytest.fixture(scope="module")
def data() -> dict:
    return scenes(2, size=32, seed=4)


def _outputs(model: nn.Module, data: dict) -> list[torch.Tensor]:
    args = [data[K.VIEWS], data[K.VALID], data[K.TEXT]]
    if model.name == "tokens":
        args.append(data[K.PROPRIO])
    pred = model.predict(*args)
    return [v for v in vars(pred).values() if isinstance(v, torch.Tensor)]


def _saved(tmp_path: Path, name: str = "keypoint") -> tuple[nn.Module, Path]:
    torch.manual_seed(0)
    model = MODELS[name]()
    save_model(model, tmp_path, extra={"codec": {"bins": 8}})
    return model, tmp_path


@pytest.mark.parametrize("name", sorted(MODELS))
def test_round_trip_is_exact(name: str, tmp_path: Path, data: dict) -> None:
    torch.manual_seed(0)
    model = MODELS[name]()
    with torch.no_grad():  # move every weight off its initial value
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.01)
    model.eval()
    extra = {"normalizer": {"mean": [0.1, 0.2], "std": [1.0, 2.0]}, "note": "ok"}
    path = save_model(model, tmp_path, extra=extra)
    assert path == tmp_path / f"{name}.json"
    assert (tmp_path / f"{name}.safetensors").is_file()
    loaded, got_extra = load_model(tmp_path, name)
    assert type(loaded) is type(model) and not loaded.training
    assert loaded.config == model.config
    assert got_extra == extra
    for a, b in zip(_outputs(model, data), _outputs(loaded, data), strict=True):
        assert torch.equal(a, b)
    manifest = read_manifest(tmp_path, name)
    assert manifest["format_version"] == FORMAT_VERSION
    assert set(manifest["tensors"]) == set(model.state_dict())


def test_weights_file_is_safetensors(tmp_path: Path) -> None:
    _saved(tmp_path)
    raw = (tmp_path / "keypoint.safetensors").read_bytes()
    header_len = int.from_bytes(raw[:8], "little")
    header = json.loads(raw[8 : 8 + header_len])
    assert header["__metadata__"]["model"] == "keypoint"


def test_missing_files(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match=r"keypoint\.json: no checkpoint manifest"):
        load_model(tmp_path, "keypoint")
    _saved(tmp_path)
    (tmp_path / "keypoint.safetensors").unlink()
    with pytest.raises(CheckpointError, match=r"keypoint\.safetensors: weights file is missing"):
        load_model(tmp_path, "keypoint")


def test_truncated_and_corrupt_weights(tmp_path: Path) -> None:
    _saved(tmp_path)
    weights = tmp_path / "keypoint.safetensors"
    raw = weights.read_bytes()
    weights.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CheckpointError, match="truncated"):
        load_model(tmp_path, "keypoint")
    flipped = bytearray(raw)
    flipped[len(raw) // 2] ^= 0xFF
    weights.write_bytes(bytes(flipped))
    with pytest.raises(CheckpointError, match="corrupt"):
        load_model(tmp_path, "keypoint")


def _edit_manifest(directory: Path, model: str, **changes: object) -> None:
    path = directory / f"{model}.json"
    manifest = json.loads(path.read_text())
    manifest.update(changes)
    path.write_text(json.dumps(manifest))


def test_corrupt_manifest(tmp_path: Path) -> None:
    _saved(tmp_path)
    (tmp_path / "keypoint.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="not a readable JSON manifest"):
        load_model(tmp_path, "keypoint")
    (tmp_path / "keypoint.json").write_text("[1, 2]")
    with pytest.raises(CheckpointError, match="not a checkpoint manifest"):
        load_model(tmp_path, "keypoint")


def test_wrong_format_version_and_name(tmp_path: Path) -> None:
    _saved(tmp_path)
    _edit_manifest(tmp_path, "keypoint", format_version=FORMAT_VERSION + 1)
    with pytest.raises(CheckpointError, match="format_version"):
        load_model(tmp_path, "keypoint")
    _saved(tmp_path)
    _edit_manifest(tmp_path, "keypoint", name="mask")
    with pytest.raises(CheckpointError, match="holds model 'mask'"):
        load_model(tmp_path, "keypoint")
    _saved(tmp_path)
    _edit_manifest(tmp_path, "keypoint", **{"class": "clapmpc.coarse.other:Other"})
    with pytest.raises(CheckpointError, match="saved from class"):
        load_model(tmp_path, "keypoint")


def test_unknown_name(tmp_path: Path) -> None:
    _saved(tmp_path)
    with pytest.raises(CheckpointError, match=r"unknown coarse model 'keypoint'; available: mask, tokens"):
        load_model(tmp_path, "keypoint", registry={"mask": "x:Y", "tokens": "x:Z"})


def test_config_and_shape_mismatch(tmp_path: Path) -> None:
    model, _ = _saved(tmp_path)
    config = model.config.to_dict()
    # a config whose tensors have other shapes than the saved ones
    _edit_manifest(tmp_path, "keypoint", config={**config, "yaw_bins": 6})
    with pytest.raises(CheckpointError, match=r"does not match KeypointModel.*aux\.2\.weight"):
        load_model(tmp_path, "keypoint")
    _edit_manifest(tmp_path, "keypoint", config={**config, "no_such_field": 1})
    with pytest.raises(CheckpointError, match="unknown keys"):
        load_model(tmp_path, "keypoint")
    _edit_manifest(tmp_path, "keypoint", config={**config, "image_size": 33})
    with pytest.raises(CheckpointError, match="multiple of the patch size"):
        load_model(tmp_path, "keypoint")
    # the caller expects another config
    _saved(tmp_path)
    with pytest.raises(CheckpointError, match="differs from the expected one in"):
        load_model(tmp_path, "keypoint", config=dataclasses.replace(model.config, yaw_bins=6))


def test_weights_of_another_model(tmp_path: Path) -> None:
    _saved(tmp_path)
    other = tmp_path / "other"
    _saved(other, "mask")
    (tmp_path / "keypoint.safetensors").write_bytes((other / "mask.safetensors").read_bytes())
    manifest = json.loads((tmp_path / "keypoint.json").read_text())
    mask_manifest = json.loads((other / "mask.json").read_text())
    manifest["weights"] = mask_manifest["weights"]  # a consistent checksum for the swapped file
    (tmp_path / "keypoint.json").write_text(json.dumps(manifest))
    with pytest.raises(CheckpointError, match="tensor names differ"):
        load_model(tmp_path, "keypoint")
    manifest["tensors"] = mask_manifest["tensors"]
    (tmp_path / "keypoint.json").write_text(json.dumps(manifest))
    with pytest.raises(CheckpointError, match="missing tensors"):
        load_model(tmp_path, "keypoint")


def test_unserializable_extra(tmp_path: Path) -> None:
    torch.manual_seed(0)
    with pytest.raises(CheckpointError, match="not JSON-serializable"):
        save_model(MODELS["tokens"](), tmp_path, extra={"array": torch.zeros(2)})
    with pytest.raises(CheckpointError, match="needs a name"):
        save_model(nn.Linear(2, 2), tmp_path)


def test_no_pickle_in_the_checkpoint_code() -> None:
    import clapmpc.coarse.checkpoint as ck

    source = Path(ck.__file__).read_text()
    assert "torch.load(" not in source and "import pickle" not in source


def _reseal(directory: Path, model: str, edit: object) -> None:
    """Edit the manifest with ``edit(manifest)`` and seal it again (a consistent, but wrong, manifest)."""
    from clapmpc.coarse.integrity import seal

    path = directory / f"{model}.json"
    manifest = json.loads(path.read_text())
    edit(manifest)  # type: ignore[operator]
    path.write_text(json.dumps(seal(manifest)))


ROW = {"primitive": "grasp", "offset": [0.0, 0.0, 0.1], "offset_spread": 0.0, "rotation": None, "rotations": [],
       "keep_rotation": False, "top_down": True, "gripper_width": 0.0, "approach": [0.0, 0.0, -1.0],
       "direction": [0.0, 0.0, 0.0], "distance": 0.0, "above_floor": None, "samples": 3}  # fmt: skip


def test_the_digest_covers_the_manifest_and_the_weights(tmp_path: Path) -> None:
    _saved(tmp_path)
    manifest = read_manifest(tmp_path, "keypoint")
    assert manifest["format_version"] == 2 and len(manifest["sha256"]) == 64
    _edit_manifest(tmp_path, "keypoint", extra={"codec": {"bins": 9}})  # valid, but not what was saved
    with pytest.raises(CheckpointError, match=r"keypoint\.json: content differs from its sha256 digest"):
        load_model(tmp_path, "keypoint")
    _saved(tmp_path)
    manifest = json.loads((tmp_path / "keypoint.json").read_text())
    del manifest["sha256"]
    (tmp_path / "keypoint.json").write_text(json.dumps(manifest))
    with pytest.raises(CheckpointError, match=r"keypoint\.json: no 'sha256' digest"):
        load_model(tmp_path, "keypoint")
    manifest["format_version"] = 1  # format 1 (before the digest) is still read
    (tmp_path / "keypoint.json").write_text(json.dumps(manifest))
    assert load_model(tmp_path, "keypoint")[1] == {"codec": {"bins": 8}}


def test_the_manifest_is_checked_against_its_schema(tmp_path: Path) -> None:
    cases = [
        (lambda m: m.pop("tensors"), r"not a checkpoint manifest; expected keys"),
        (lambda m: m.update(comment="hi"), r"unknown fields \['comment'\]"),
        (lambda m: m["weights"].update(sha256="xyz"), r"weights\.sha256: expected 64 hex digits"),
        (lambda m: next(iter(m["tensors"].values())).update(shape=[-1]), r"tensors\..*\.shape: expected a list"),
        (lambda m: m["extra"].update(templates={"grasp": {**ROW, "primitive": "wave"}}),
         r"extra\.templates\['grasp'\]\.primitive: expected one of \['reach', 'grasp'"),
        (lambda m: m["extra"].update(templates={"grasp": {k: v for k, v in ROW.items() if k != "offset"}}),
         r"extra\.templates\['grasp'\]\.offset: expected 3 finite numbers"),
        (lambda m: m["extra"].update(templates={"grasp": {k: v for k, v in ROW.items() if k != "gripper_width"}}),
         r"\.gripper_width: expected a finite number or null"),
    ]  # fmt: skip
    for edit, message in cases:
        _saved(tmp_path)
        _reseal(tmp_path, "keypoint", edit)
        with pytest.raises(CheckpointError, match=message) as info:
            load_model(tmp_path, "keypoint")
        assert "keypoint.json" in str(info.value)
    _saved(tmp_path)
    _reseal(tmp_path, "keypoint", lambda m: m["extra"].update(templates={"grasp": ROW}))
    assert load_model(tmp_path, "keypoint")[1]["templates"]["grasp"] == ROW


def test_non_finite_weights_are_refused_naming_the_tensor(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = MODELS["mask"]()
    name = sorted(model.state_dict())[3]
    with torch.no_grad():
        model.state_dict()[name].view(-1)[0] = float("nan")
    save_model(model, tmp_path)
    with pytest.raises(
        CheckpointError, match=rf"mask\.safetensors: tensor '{name}' holds 1 of \d+ values that are not"
    ):
        load_model(tmp_path, "mask")
