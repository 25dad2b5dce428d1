import torch
from torch_geometric.nn import GATConv

from codesign_ros.gat import FixedGraph, dense_gat, reference_gat
from codesign_ros.graph import build_graph
from codesign_ros.morphology import random_body


def _case(rng, heads, concat, batch=16):
    g = build_graph(random_body((5, 5), rng))
    graph = FixedGraph(torch.as_tensor(g.edge_index), g.num_nodes)
    torch.manual_seed(int(rng.integers(1 << 30)))
    conv = GATConv(7, 8, heads=heads, concat=concat, edge_dim=2)
    torch.nn.init.normal_(conv.bias)  # nonzero, so the bias path is checked too
    x = torch.randn(batch, g.num_nodes, 7)
    pos = torch.randn(batch, g.num_nodes, 2)
    return conv, graph, x, pos


def test_dense_gat_equals_pyg_gatconv(rng):
    for heads, concat in [(1, True), (2, True), (3, False)]:
        for scale in (1.0, 10.0):
            conv, graph, x, pos = _case(rng, heads, concat)
            torch.testing.assert_close(dense_gat(conv, graph, x, pos, scale),
                                       reference_gat(conv, graph, x, pos, scale),
                                       atol=2e-5, rtol=1e-5)


def test_dense_gat_gradients_equal_pyg_gatconv(rng):
    conv, graph, x, pos = _case(rng, 2, True)
    grads = []
    for fn in (dense_gat, reference_gat):
        conv.zero_grad()
        xg, pg = x.clone().requires_grad_(), pos.clone().requires_grad_()
        (fn(conv, graph, xg, pg, 10.0) ** 2).sum().backward()
        grads.append([xg.grad, pg.grad] + [p.grad.clone() for p in conv.parameters()])
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)


def test_attention_is_a_distribution_over_each_nodes_neighbours_and_itself(rng):
    conv, graph, x, pos = _case(rng, 2, True)
    _, alpha = dense_gat(conv, graph, x, pos, 10.0, return_attention=True)
    torch.testing.assert_close(alpha.sum(-1), torch.ones(alpha.shape[:-1]))
    off_graph = torch.isinf(graph.mask)
    assert torch.all(alpha[..., off_graph] == 0)
    assert torch.all(alpha[..., ~off_graph] > 0)


def test_the_fused_actor_critic_path_equals_two_gatconv_calls(rng):
    from codesign_ros.policies import PolicyConfig, make_actor_critic
    body = random_body((5, 5), rng)
    fast = make_actor_critic("gat-local", body, "Thrower-v0", seed=1)
    slow = make_actor_critic("gat-local", body, "Thrower-v0", PolicyConfig(fast_gat=False),
                             seed=1)
    obs = torch.randn(8, fast.graph.num_nodes, fast.node_dim)
    for a, b in zip(fast(obs), slow(obs)):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(fast.actor(obs), slow.actor(obs), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(fast.critic(obs), slow.critic(obs), atol=1e-5, rtol=1e-5)
