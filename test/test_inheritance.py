import numpy as np
import pytest
import torch

from codesign_ros.envs import RobotEnv, describe
from codesign_ros.graph import actuator_correspondence, build_graph
from codesign_ros.inheritance import map_weights
from codesign_ros.morphology import mutate, random_body
from codesign_ros.policies import make_actor_critic

from conftest import PAPER_TASKS


def _perturb(model, seed):
    """Give every parameter distinct nonzero values, as training would."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.3)
        model.obs_norm.mean.add_(torch.randn(model.obs_norm.mean.shape, generator=g,
                                             dtype=torch.float64))
        model.obs_norm.count.fill_(100.0)


def _obs(model, env, seed):
    flat = env.reset(seed)
    for _ in range(5):
        flat, *_ = env.step(np.random.default_rng(seed).uniform(-1, 1, env.num_actuators))
    obs = env.graph_obs(flat) if model.obs_kind == "graph" else flat
    return torch.from_numpy(obs).unsqueeze(0)


def _pairs(rng, n):
    out = []
    while len(out) < n:
        parent = random_body((5, 5), rng)
        child = mutate(parent, rng)
        match = actuator_correspondence(build_graph(child), build_graph(parent))
        if (match >= 0).any() and (match < 0).any():  # both matched and new actuators
            out.append((parent, child, match))
    return out


@pytest.mark.parametrize("method", ["gat-local", "gat-global"])
def test_map_weights_copies_matched_rows_and_whole_layers(method, rng):
    for k, (pb, cb, match) in enumerate(_pairs(rng, 4)):
        parent = make_actor_critic(method, pb, "Thrower-v0", seed=k)
        _perturb(parent, k)
        child = map_weights(parent, pb, cb, "Thrower-v0", seed=100 + k)
        fresh = make_actor_critic(method, cb, "Thrower-v0", seed=100 + k)
        ps, cs = parent.state_dict(), child.state_dict()
        for name in cs:
            if name.startswith(("actor_out", "log_std")):
                continue
            torch.testing.assert_close(cs[name], ps[name], rtol=0, atol=0, msg=name)
        hit, new = np.flatnonzero(match >= 0), np.flatnonzero(match < 0)
        for name in ("actor_out.weight", "actor_out.bias", "log_std"):
            torch.testing.assert_close(cs[name][hit], ps[name][match[hit]], rtol=0, atol=0)
            # new actuators: fresh random rows, not copies of any parent row
            torch.testing.assert_close(cs[name][new], fresh.state_dict()[name][new])
        for i in new:
            assert not any(torch.equal(cs["actor_out.weight"][i], row)
                           for row in ps["actor_out.weight"])


@pytest.mark.parametrize("task", PAPER_TASKS)
@pytest.mark.parametrize("method", ["gat-local", "mlp-transfer"])
def test_inheriting_into_the_parents_own_body_keeps_the_policy(task, method, rng):
    body = random_body((5, 5), rng)
    parent = make_actor_critic(method, body, task, seed=3)
    _perturb(parent, 3)
    child = map_weights(parent, body, body, task, seed=4)
    env = RobotEnv(task, body)
    obs = _obs(parent, env, 0)
    if method == "mlp-transfer":
        # the transfer starts a fresh normaliser, so compare on the normalised input
        child.obs_norm.load_state_dict(parent.obs_norm.state_dict())
    with torch.no_grad():
        pm, pv = parent(obs)
        cm, cv = child(obs)
    torch.testing.assert_close(cm, pm, rtol=0, atol=0)
    torch.testing.assert_close(cv, pv, rtol=0, atol=0)
    torch.testing.assert_close(child.log_std, parent.log_std, rtol=0, atol=0)
    env.close()


@pytest.mark.parametrize("task", PAPER_TASKS)
def test_mlp_transfer_maps_input_columns_by_grid_position(task, rng):
    from codesign_ros.graph import node_correspondence
    for k, (pb, cb, match) in enumerate(_pairs(rng, 2)):
        parent = make_actor_critic("mlp-transfer", pb, task, seed=k)
        _perturb(parent, k)
        child, mapping = map_weights(parent, pb, cb, task, seed=50 + k, return_mapping=True)
        fresh = make_actor_critic("mlp-transfer", cb, task, seed=50 + k)
        lp, _, _ = describe(task, pb)
        lc, _, _ = describe(task, cb)
        nodes = node_correspondence(build_graph(cb), build_graph(pb))
        np.testing.assert_array_equal(mapping.nodes, nodes)
        for net in ("actor_body", "critic_body"):
            wc = getattr(child, net)[0].weight
            wp = getattr(parent, net)[0].weight
            wf = getattr(fresh, net)[0].weight
            torch.testing.assert_close(wc[:, lc.task_columns()], wp[:, lp.task_columns()])
            for i, j in enumerate(nodes):
                if j >= 0:
                    torch.testing.assert_close(wc[:, lc.x_column(i)], wp[:, lp.x_column(j)])
                    torch.testing.assert_close(wc[:, lc.y_column(i)], wp[:, lp.y_column(j)])
                else:
                    torch.testing.assert_close(wc[:, lc.x_column(i)], wf[:, lc.x_column(i)])
            torch.testing.assert_close(getattr(child, net)[0].bias, getattr(parent, net)[0].bias)
            torch.testing.assert_close(getattr(child, net)[2].weight,
                                       getattr(parent, net)[2].weight)
        torch.testing.assert_close(child.critic_out.weight, parent.critic_out.weight)
        hit, new = np.flatnonzero(match >= 0), np.flatnonzero(match < 0)
        torch.testing.assert_close(child.actor_out.weight[hit], parent.actor_out.weight[match[hit]])
        torch.testing.assert_close(child.actor_out.weight[new], fresh.actor_out.weight[new])
        torch.testing.assert_close(child.obs_norm.mean, fresh.obs_norm.mean)  # fresh normaliser


def test_map_weights_rejects_a_body_that_is_not_the_parents(rng):
    a, b = random_body((5, 5), rng), random_body((5, 5), rng)
    parent = make_actor_critic("gat-local", a, "Thrower-v0", seed=0)
    with pytest.raises(ValueError, match="not the body"):
        map_weights(parent, b, a, "Thrower-v0")
