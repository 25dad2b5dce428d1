from dataclasses import replace

import numpy as np
import pytest
import torch

from codesign_ros.policies import make_actor_critic
from codesign_ros.ppo import PPOConfig, train_ppo

# A walker body (two legs of horizontal actuators) on Walker-v0: measured to leave the
# untrained policy's return (about 0.01: it stands still) within 20-40 PPO updates.
WALKER = np.array([[3, 3, 3, 3, 3],
                   [3, 3, 3, 3, 3],
                   [3, 3, 0, 3, 3],
                   [3, 3, 0, 3, 3],
                   [3, 3, 0, 3, 3]])

TINY = PPOConfig(num_steps=16, num_envs=2, num_minibatches=2, update_epochs=1, num_updates=2,
                 eval_interval=1, episode_steps=50)


def test_the_same_seed_gives_the_same_training():
    results = []
    for _ in range(2):
        model = make_actor_critic("gat-local", WALKER, "Thrower-v0", seed=5)
        res = train_ppo(model, "Thrower-v0", TINY, seed=9)
        results.append((res, torch.cat([p.detach().flatten() for p in model.parameters()])))
    (a, wa), (b, wb) = results
    assert a.curve == b.curve and a.fitness == b.fitness
    assert torch.equal(wa, wb)
    model = make_actor_critic("gat-local", WALKER, "Thrower-v0", seed=5)
    other = train_ppo(model, "Thrower-v0", TINY, seed=10)
    assert [c["eval_return"] for c in other.curve] != [c["eval_return"] for c in a.curve]


@pytest.mark.parametrize("method", ["mlp", "gat-local"])
def test_a_held_policy_gives_the_same_bits(method):
    """A rollout holds the policy fixed (``held``): actions, log-probabilities the same bits."""
    from codesign_ros.simulation import EnvSpec, LocalEnvs
    model = make_actor_critic(method, WALKER, "Thrower-v0", seed=3)
    envs = LocalEnvs(EnvSpec("Thrower-v0", WALKER, 2, model.obs_kind, reset_seed=1))
    obs = torch.from_numpy(envs.reset())
    model.update_normalizer(obs + 0.5)  # statistics away from their start
    with torch.no_grad():
        model.log_std.add_(0.3)
    outs = []
    for hold in (False, True):
        gen = torch.Generator().manual_seed(7)
        with model.held() if hold else torch.no_grad():
            mean = model.actor(obs)
            action = model.sample(mean, gen)
            outs.append((mean, action, model.log_prob(mean, action)))
    for plain, held in zip(*outs):
        assert torch.equal(plain, held)
    with model.held(), pytest.raises(RuntimeError, match="held fixed"):
        model.update_normalizer(obs)
    assert model._std is None and model.obs_norm._held is None  # released after the block
    envs.close()


def test_a_rollouts_log_probabilities_at_once_are_those_of_each_step():
    """LocalEnvs.rollout takes the log-probabilities of all its steps in one call."""
    from types import SimpleNamespace

    from codesign_ros.policies import ActorCritic
    gen = torch.Generator().manual_seed(0)
    for actuators in range(1, 65):
        policy = SimpleNamespace(log_std=0.5 * torch.randn(actuators, generator=gen))
        means = torch.randn(128, 4, actuators, generator=gen)
        actions = means + torch.randn(128, 4, actuators, generator=gen)
        each = torch.stack([ActorCritic.log_prob(policy, means[t], actions[t])
                            for t in range(128)])
        assert torch.equal(ActorCritic.log_prob(policy, means, actions), each), actuators


def test_fitness_is_the_best_evaluation_and_counts_every_sim_step():
    model = make_actor_critic("mlp", WALKER, "Thrower-v0", seed=0)
    res = train_ppo(model, "Thrower-v0", TINY, seed=0)
    assert res.fitness == max(c["eval_return"] for c in res.curve)
    assert res.initial_return == res.curve[0]["eval_return"]
    assert [c["update"] for c in res.curve] == [0, 1, 2]
    assert res.env_steps == 2 * 16 * 2
    assert res.sim_steps == res.env_steps + 3 * 50  # three evaluation episodes of 50 steps
    # and without episode_steps an episode is the task's own: Thrower-v0's 300 steps
    full = train_ppo(make_actor_critic("mlp", WALKER, "Thrower-v0", seed=0), "Thrower-v0",
                     replace(TINY, num_updates=1, eval_interval=2, episode_steps=0), seed=0)
    assert full.sim_steps == full.env_steps + 2 * 300


@pytest.mark.parametrize("method", ["mlp", "gat-local"])
def test_the_model_ends_with_the_weights_of_its_best_evaluation(method):
    # fitness is the best evaluation: the weights kept are the snapshot taken there (normaliser
    # included), not the ones PPO ends with
    model = make_actor_critic(method, WALKER, "Thrower-v0", seed=0)
    snapshots = {}

    def keep(entry):
        snapshots[entry["update"]] = {k: v.clone() for k, v in model.state_dict().items()}

    cfg = PPOConfig(num_steps=16, num_envs=2, num_minibatches=2, update_epochs=2,
                    num_updates=6, eval_interval=1, learning_rate=3e-3, episode_steps=100)
    res = train_ppo(model, "Thrower-v0", cfg, seed=4, on_eval=keep)
    returns = {c["update"]: c["eval_return"] for c in res.curve}
    assert returns[res.best_update] == res.fitness == max(returns.values())
    assert res.best_update < cfg.num_updates  # for this seed (so snapshot != last weights)
    final = model.state_dict()
    for name, value in snapshots[res.best_update].items():
        assert torch.equal(final[name], value), name
    # and they are not simply the last weights: the snapshots differ from update to update
    assert not torch.equal(snapshots[6]["log_std"], snapshots[0]["log_std"])
    from codesign_ros.ppo import evaluate_policy, evaluation_seed
    assert evaluate_policy(model, evaluation_seed(4), episode_steps=100)[0] == res.fitness


@pytest.mark.parametrize("kw, why", [
    ({"num_minibatches": 3}, "divisible"),
    ({"num_envs": 0}, "num_envs must be >= 1"),
    ({"action_mode": "tanh"}, "action_mode"),
])
def test_bad_ppo_settings_are_rejected(kw, why):
    with pytest.raises(ValueError, match=why):
        PPOConfig(**kw)


@pytest.mark.slow
@pytest.mark.parametrize("method, updates, margin", [("mlp", 20, 1.0), ("gat-local", 24, 0.05)])
def test_ppo_learns_to_walk(method, updates, margin):
    # The bars are what learning means on this body: untrained, it stands still (a return of
    # about 0.01: its centre of mass moves a hundredth of a voxel); the MLP must carry it a
    # voxel forward (a return of 1), the paper's GAT must climb clearly off the spot. At
    # EvoGym's learning rate (2.5e-4) that took 40 updates (the MLP reached about 3) and 60
    # (the GAT about 0.1). At 3e-3, as here, it takes less than half (measured, eval every 2:
    # the MLP 1.19 at 16 updates, 2.66 at 20; the GAT 0.057 at 14, 0.147 at 20, 2.25 at 24).
    model = make_actor_critic(method, WALKER, "Walker-v0", seed=0)
    cfg = PPOConfig(num_updates=updates, eval_interval=updates // 3, learning_rate=3e-3)
    res = train_ppo(model, "Walker-v0", cfg, seed=1)
    untrained = res.initial_return
    evals = [c["eval_return"] for c in res.curve]
    assert abs(untrained) < 0.05
    assert evals[-1] > untrained + margin, evals
    assert evals[-1] > 5 * max(untrained, 0.001), evals
