"""The state-dependence measures (diagnostics.py) and the learning benchmark that records them."""
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from codesign_ros.diagnostics import episode_observations, state_dependence
from codesign_ros.morphology import random_body
from codesign_ros.policies import PolicyConfig, make_actor_critic
from codesign_ros.ppo import evaluate_policy

ROOT = Path(__file__).resolve().parent.parent
BODY = random_body((4, 4), np.random.default_rng(3))
VARIANTS = [("mlp", {}), ("gat-local", {}), ("gat-global", {}),
            ("gat-local", {"actor_head": "shared", "node_norm": "node"})]


@pytest.mark.parametrize("method, policy", VARIANTS)
def test_actor_parts_are_the_actor(method, policy):
    model = make_actor_critic(method, BODY, "Walker-v0", PolicyConfig(**policy), seed=1)
    obs = torch.from_numpy(episode_observations(model, seed=4, episode_steps=20))
    with torch.no_grad():
        parts = model.actor_parts(obs)
        assert torch.equal(parts["mean"], model.actor(obs))
        if method != "mlp":
            assert parts["pooled"].shape == (20, 64)
        assert parts["hidden"].shape[0] == 20 and parts["hidden"].shape[-1] == 64


def test_the_episode_is_the_evaluation_episode():
    model = make_actor_critic("gat-local", BODY, "Walker-v0", seed=1)
    obs = episode_observations(model, seed=4, episode_steps=30)
    assert obs.shape[0] == 30
    # the same episode again, and its actions replay the evaluation's return
    again = episode_observations(model, seed=4, episode_steps=30)
    assert np.array_equal(obs, again)
    ret, steps = evaluate_policy(model, seed=4, episode_steps=30)
    assert steps == 30 and np.isfinite(ret)


def test_a_constant_posture_has_no_time_dependence_and_a_feedback_policy_has_some():
    model = make_actor_critic("gat-local", BODY, "Walker-v0", seed=1)
    posture = torch.linspace(-0.5, 0.5, model.num_actuators)
    with torch.no_grad():  # the output layer ignores its input: u = posture in every state
        model.actor_out.weight.zero_()
        model.actor_out.bias.copy_(posture)
    d = state_dependence(model, seed=4, episode_steps=40)
    assert d["steps"] == 40
    assert d["action_std_time"] == 0.0 and d["action_std_time_frozen"] == 0.0
    assert d["action_abs"] == pytest.approx(float(posture.abs().mean()), rel=1e-6)
    assert d["action_spread"] == pytest.approx(float(posture.double().std(correction=0)),
                                               rel=1e-6)
    # the pooled vector still moves with the state; its split is over its 64 units
    assert d["pooled"]["std_time"] > 0 and d["pooled"]["std_units"] > 0
    # a policy that reads the state: its commands move
    fresh = make_actor_critic("mlp", BODY, "Walker-v0", seed=1)
    with torch.no_grad():
        fresh.actor_out.weight.mul_(100.0)
    moving = state_dependence(fresh, seed=4, episode_steps=40)
    assert moving["action_std_time"] > 0 and "pooled" not in moving


@pytest.mark.parametrize("method", ["mlp", "gat-local"])
def test_freezing_the_configuration_holds_exactly_the_position_inputs(method):
    from codesign_ros.diagnostics import freeze_configuration
    from codesign_ros.envs import describe
    model = make_actor_critic(method, BODY, "Walker-v0", seed=1)
    obs = episode_observations(model, seed=4, episode_steps=25)
    frozen = freeze_configuration(model, obs)
    if method == "mlp":
        layout, _, _ = describe("Walker-v0", BODY)
        held = np.zeros(obs.shape[1], bool)
        held[layout.pre:layout.pre + 2 * layout.num_points] = True
    else:
        held = np.zeros(obs.shape[1:], bool)
        held[:, 0:4] = True
    assert np.allclose(frozen[:, held], obs[:, held].mean(axis=0), atol=1e-6)
    assert np.all(frozen[:, held] == frozen[:1, held])   # constant in time
    assert np.array_equal(frozen[:, ~held], obs[:, ~held])  # the rest as played
    assert not np.array_equal(obs[:, held], frozen[:, held])


def test_the_learning_benchmark_records_the_diagnosis_without_changing_training(tmp_path):
    import learning_compare as bench  # bench/ is on the tests' path (pytest.ini)
    spec = {"task": "Walker-v0", "variant": "gat-local/rows", "body": "b",
            "body_array": BODY.tolist(), "seed": 1, "updates": 2, "every": 1,
            "episode_steps": 50, "path": str(tmp_path / "run.json"), "expect_curve": None}
    first = bench.train_one(dict(spec))
    assert [d["update"] for d in first["state_dependence"]] == [0, 1, 2]
    assert first["episode_steps"] == 50 and first["state_dependence"][0]["steps"] == 50
    assert json.loads((tmp_path / "run.json").read_text()) == first
    # the curve is training's own: the same run with the diagnosis left out gives it too
    from codesign_ros.ppo import PPOConfig, derive_seed, train_ppo
    model = make_actor_critic("gat-local", BODY, "Walker-v0", seed=derive_seed(1, 7))
    res = train_ppo(model, "Walker-v0", PPOConfig(num_updates=2, eval_interval=1,
                                                                 episode_steps=50), seed=1)
    assert [[e["update"], e["eval_return"]] for e in res.curve] == first["curve"]
    # a rerun that does not give its stored curve says so in its file, and in the summary
    again = bench.train_one({**spec, "expect_curve": first["curve"]})
    assert "stored_curve_differs" not in again and again["curve"] == first["curve"]
    other = bench.train_one({**spec, "expect_curve": [[0, 0.0]]})
    assert other["stored_curve_differs"] == [[0, 0.0]]
    summary, md = bench.summarize_diagnosis(_tree(tmp_path, other), ["gat-local/rows"],
                                            ["Walker-v0"])
    assert summary["reruns_not_reproduced"] == ["Walker-v0 gat-local/rows b seed 1"]
    assert "did not reproduce" in md
    assert summary["tasks"]["Walker-v0"]["gat-local/rows"]["runs"] == 1


def _tree(tmp_path, run: dict):
    """A benchmark folder holding one run file, as learning_compare lays them out."""
    out = tmp_path / "bench"
    path = out / "runs" / run["task"] / run["variant"].replace("/", "_") / "b-seed1.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(run))
    return out
