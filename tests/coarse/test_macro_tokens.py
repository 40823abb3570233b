"""MacroTokenModel: shapes, parallel decoding, overfitting text-dependent tokens, ignored entries, config."""

from __future__ import annotations

import pytest
import torch

from clapmpc.coarse.macro_tokens import MacroTokenConfig, MacroTokenModel
from clapmpc.errors import ConfigError, DatasetError
from clapmpc.schema import batch as K
from tests.coarse.synthetic_views import (
    TINY,
    scenes,
    single_thread,  # noqa: F401 (autouse fixture)
    train,
)

SMALL = MacroTokenConfig(
    **TINY,
    pooled_side=2,
    decoder_layers=1,
    horizon=2,
    action_dims=3,
    bins=8,
    proprio_dim=4,
)


@pytest.fixture(scope="module")
def data() -> dict:
    return scenes(4, size=32, seed=3)


def test_shapes_and_probabilities(data: dict) -> None:
    torch.manual_seed(0)
    model = MacroTokenModel(SMALL)
    loss, metrics = model(data)
    assert loss.dim() == 0 and torch.isfinite(loss)
    assert set(metrics) == {"loss", "token_accuracy", "token_within_one"}
    loss.backward()
    assert all(p.grad is not None for p in model.parameters() if p.requires_grad)
    pred = model.eval().predict(data[K.VIEWS], data[K.VALID], data[K.TEXT], data[K.PROPRIO])
    b = len(data[K.TEXT])
    assert pred.tokens.shape == pred.probs.shape == (b, 2, 3)
    assert pred.tokens.dtype == torch.long and ((pred.tokens >= 0) & (pred.tokens < 8)).all()
    assert pred.distribution.shape == (b, 2, 3, 8)
    torch.testing.assert_close(pred.distribution.sum(-1), torch.ones(b, 2, 3))
    torch.testing.assert_close(pred.probs, pred.distribution.max(-1).values)


def test_overfits_text_dependent_tokens(data: dict) -> None:
    torch.manual_seed(0)
    model = MacroTokenModel(SMALL)
    losses = train(model, data, steps=150)
    assert losses[-1] < losses[0] / 10, (losses[0], losses[-1])
    model.eval()
    pred = model.predict(data[K.VIEWS], data[K.VALID], data[K.TEXT], data[K.PROPRIO])
    # pairs of samples share an image and differ in the named block (and so in their tokens)
    assert not torch.equal(data[K.TOKENS][0::2], data[K.TOKENS][1::2])
    assert torch.equal(pred.tokens, data[K.TOKENS])
    _, metrics = model(data)
    assert metrics["token_accuracy"] == 1.0


def test_ignored_tokens(data: dict) -> None:
    torch.manual_seed(0)
    model = MacroTokenModel(SMALL).eval()
    batch = dict(data)
    tokens = data[K.TOKENS].clone()
    tokens[:, 1] = K.IGNORE_INDEX  # the second step lies past the end of the episode
    batch[K.TOKENS] = tokens
    loss, _ = model(batch)
    full, _ = model(data)
    assert torch.isfinite(loss) and not torch.isclose(loss, full)
    batch[K.TOKENS] = torch.full_like(tokens, K.IGNORE_INDEX)
    loss, _ = model(batch)
    assert loss.item() == 0.0


def test_bad_inputs_are_named(data: dict) -> None:
    model = MacroTokenModel(SMALL)
    with pytest.raises(DatasetError, match="proprio"):
        model({k: v for k, v in data.items() if k != K.PROPRIO})
    batch = dict(data)
    batch[K.PROPRIO] = torch.zeros(len(data[K.TEXT]), 5)
    with pytest.raises(ConfigError, match="proprio"):
        model(batch)
    batch = dict(data)
    batch[K.TOKENS] = data[K.TOKENS][:, :1]
    with pytest.raises(ConfigError, match="tokens"):
        model(batch)
    batch[K.TOKENS] = data[K.TOKENS].clone()
    batch[K.TOKENS][0, 0, 0] = SMALL.bins  # labels quantized with more bins than the model has
    with pytest.raises(DatasetError, match=r"tokens holds 8; expected ids in \[0, 8\)"):
        model(batch)


def test_config_validation_and_round_trip() -> None:
    assert MacroTokenConfig.from_dict(SMALL.to_dict()) == SMALL
    with pytest.raises(ConfigError, match="bins"):
        MacroTokenConfig(bins=1)
    with pytest.raises(ConfigError, match="pooled_side"):
        MacroTokenConfig(image_size=32, pooled_side=8)
    with pytest.raises(ConfigError, match="horizon"):
        MacroTokenConfig(horizon=0)
