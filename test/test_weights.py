import numpy as np
import pytest
import torch

from codesign_ros import weights
from codesign_ros.morphology import random_body
from codesign_ros.policies import PolicyConfig, make_actor_critic


@pytest.mark.parametrize("method, policy", [("gat-global", {}), ("mlp", {}),
                                            ("gat-local", {"pooling": "moments",
                                                           "node_norm": "node"})])
def test_weights_round_trip_through_safetensors(method, policy, rng, tmp_path):
    body = random_body((5, 5), rng)
    model = make_actor_critic(method, body, "Catcher-v0", PolicyConfig(**policy), seed=1)
    path = tmp_path / "w.safetensors"
    weights.save(model, path, {"robot_id": "7"})
    back = weights.load(path)
    assert back.method == method and back.task == "Catcher-v0" and back.config == model.config
    np.testing.assert_array_equal(back.body, body)
    for (k, a), (_, b) in zip(model.state_dict().items(), back.state_dict().items()):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=k)
    assert weights.read_metadata(path.read_bytes())["robot_id"] == "7"


@pytest.mark.parametrize("blob, why", [
    (b"", "too short"),
    (b"\xff" * 8 + b"{}", "header length"),
    ((5).to_bytes(8, "little") + b"nope!", "not JSON"),
    ((2).to_bytes(8, "little") + b"{}", "no metadata"),
])
def test_corrupt_weight_blobs_give_clear_errors(blob, why):
    with pytest.raises(weights.WeightsError, match=why):
        weights.from_bytes(blob)


def test_a_truncated_blob_is_rejected(rng):
    model = make_actor_critic("mlp", random_body((5, 5), rng), "Thrower-v0", seed=0)
    data = weights.to_bytes(model)
    with pytest.raises(weights.WeightsError):
        weights.from_bytes(data[: len(data) // 2])
