"""The macro-token codec: fitting, the N-bin quantization, round trips, serialization, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from clapmpc.errors import ClapmpcError
from clapmpc.tokens import MacroTokenCodec


def test_quantization_follows_the_formula() -> None:
    codec = MacroTokenCodec([-1.0, 0.0], [1.0, 10.0], bins=8)
    x = np.array([[-1.0, 0.0], [1.0, 10.0], [0.0, 5.0], [-0.76, 1.2], [0.249, 6.249]])
    # y = clip(floor((a + 1) / 2 · N), 0, N − 1) with a the [−1, 1] normalization
    assert codec.encode(x).tolist() == [[0, 0], [7, 7], [4, 4], [0, 0], [4, 4]]
    assert codec.decode(np.array([[0, 7]])).tolist() == [[-1 + 1 / 8, 10 - 10 / 16]]
    assert np.allclose(codec.bin_width, [0.25, 1.25])


@pytest.mark.parametrize("bins", [2, 5, 16, 256])
def test_round_trip_within_half_a_bin(bins: int) -> None:
    rng = np.random.default_rng(bins)
    values = rng.normal(size=(5000, 3)) * [0.01, 0.02, 0.05] + [0.0, 0.01, -0.02]
    codec = MacroTokenCodec.fit(values, bins)
    inside = ((values >= codec.low) & (values <= codec.high)).all(axis=1)
    assert inside.mean() > 0.93  # 1st…99th percentiles of each of 3 dimensions
    error = np.abs(codec.decode(codec.encode(values[inside])) - values[inside])
    assert (error <= codec.bin_width / 2 + 1e-12).all()
    assert (error.max(axis=0) > 0.4 * codec.bin_width).all()  # (and the bound is tight)
    # torch in, torch out, same ids
    t = torch.from_numpy(values[inside])
    assert torch.equal(codec.encode(t), torch.from_numpy(codec.encode(values[inside])))
    assert (codec.decode(codec.encode(t)).double() - t).abs().max() <= codec.bin_width.max() / 2 + 1e-6


def test_outliers_clip_to_the_end_bins() -> None:
    codec = MacroTokenCodec([0.0], [1.0], bins=4)
    assert codec.encode(np.array([[-5.0], [5.0]])).tolist() == [[0], [3]]
    assert codec.normalize(np.array([[3.0]])).item() == 1.0


def test_fit_options() -> None:
    values = np.array([[0.0, 1.0, 3.0], [1.0, 1.0, 4.0], [2.0, 1.0, np.nan], [3.0, 1.0, 5.0]])
    codec = MacroTokenCodec.fit(values, 4, percentiles=(0.0, 100.0))
    assert codec.low.tolist()[0] == 0.0 and codec.high.tolist()[0] == 3.0
    assert codec.high[1] - codec.low[1] > 0  # a constant dimension gets a tiny span
    assert codec.low[2] == 3.0  # NaN ignored
    sym = MacroTokenCodec.fit(values[:, :1] - 1.0, 4, percentiles=(0.0, 100.0), symmetric=True)
    assert sym.low.tolist() == [-2.0] and sym.high.tolist() == [2.0]


def test_serialization_round_trip() -> None:
    codec = MacroTokenCodec([-0.1, -0.2], [0.1, 0.3], bins=32, names=("dx", "dy"))
    again = MacroTokenCodec.from_dict(json.loads(json.dumps(codec.to_dict())))
    assert again == codec and again.names == ("dx", "dy")
    assert "bins=32" in repr(codec) and "dx: [-0.1, 0.1]" in repr(codec)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: MacroTokenCodec([0.0], [1.0], bins=1), "bins"),
        (lambda: MacroTokenCodec([1.0], [1.0], bins=4), "exceed"),
        (lambda: MacroTokenCodec([0.0, 0.0], [1.0], bins=4), "same length"),
        (lambda: MacroTokenCodec([np.nan], [1.0], bins=4), "finite"),
        (lambda: MacroTokenCodec.fit(np.full((3, 1), np.nan), 4), "no finite value"),
        (lambda: MacroTokenCodec.fit(np.zeros((3, 1)), 4, percentiles=(50.0, 10.0)), "percentiles"),
        (lambda: MacroTokenCodec([0.0], [1.0], 4).encode(np.array([[np.nan]])), "NaN"),
        (lambda: MacroTokenCodec([0.0], [1.0], 4).encode(np.zeros((2, 2))), r"\(\.\.\., 1\)"),
        (lambda: MacroTokenCodec([0.0], [1.0], 4).decode(np.array([[4]])), r"\[0, 4\)"),
        (lambda: MacroTokenCodec([0.0], [1.0], 4).decode(np.array([[-1]])), "ignored"),
        (lambda: MacroTokenCodec.from_dict({"kind": "other"}), "not a macro-token codec"),
        (lambda: MacroTokenCodec.from_dict({"kind": "macro_tokens", "bins": 4}), "bad field"),
    ],
)
def test_bad_input_raises(make: object, message: str) -> None:
    with pytest.raises(ClapmpcError, match=message):
        make()  # type: ignore[operator]
