import pytest
import torch
from torch_geometric.nn import GATConv

from codesign_ros.gat import FixedGraph, GATLayer, dense_gat, reference_gat
from codesign_ros.graph import build_graph
from codesign_ros.morphology import random_body


def _case(rng, heads, concat, batch=16, edge_messages=False):
    g = build_graph(random_body((5, 5), rng))
    graph = FixedGraph(torch.as_tensor(g.edge_index), g.num_nodes)
    torch.manual_seed(int(rng.integers(1 << 30)))
    conv = GATConv(7, 8, heads=heads, concat=concat, edge_dim=2)
    torch.nn.init.normal_(conv.bias)  # nonzero, so the bias path is checked too
    if edge_messages:
        conv.edge_msg = torch.nn.Linear(2, heads * 8, bias=False)
    x = torch.randn(batch, g.num_nodes, 7)
    pos = torch.randn(batch, g.num_nodes, 2)
    return conv, graph, x, pos


@pytest.mark.parametrize("in_dim,channels,heads,concat", [(7, 8, 1, True), (23, 16, 2, True),
                                                           (64, 8, 8, True), (5, 4, 3, False)])
def test_gatlayer_holds_gatconvs_parameters_drawn_as_gatconv_draws_them(in_dim, channels, heads,
                                                                         concat):
    # the policies build GATLayer, not GATConv: the same seed must give the same weights (and
    # leave the RNG where GATConv leaves it), under the same names, in the same order
    torch.manual_seed(3)
    ours, after_ours = GATLayer(in_dim, channels, heads, concat), torch.rand(4)
    torch.manual_seed(3)
    pyg = GATConv(in_dim, channels, heads=heads, concat=concat, edge_dim=2)
    after_pyg = torch.rand(4)
    assert [n for n, _ in ours.named_parameters()] == [n for n, _ in pyg.named_parameters()]
    for (name, a), b in zip(ours.named_parameters(), pyg.parameters()):
        assert torch.equal(a, b), name
    assert torch.equal(after_ours, after_pyg)
    # and the GATConv it hands reference_gat shares its parameters, gradients included
    conv = ours.as_gatconv()
    assert all(a is b for a, b in zip(ours.parameters(), conv.parameters()))


@pytest.mark.parametrize("edge_messages", [False, True])
def test_dense_gat_equals_pyg_gatconv(rng, edge_messages):
    # with edge messages the reference is GATConv's own attention weights times each edge's
    # offset, summed edge by edge
    for heads, concat in [(1, True), (2, True), (3, False)]:
        for scale in (1.0, 10.0):
            conv, graph, x, pos = _case(rng, heads, concat, edge_messages=edge_messages)
            torch.testing.assert_close(dense_gat(conv, graph, x, pos, scale),
                                       reference_gat(conv, graph, x, pos, scale),
                                       atol=2e-5, rtol=1e-5)


def test_edge_messages_add_the_attention_weighted_offsets(rng):
    conv, graph, x, pos = _case(rng, 2, True, batch=2, edge_messages=True)
    with_msg = dense_gat(conv, graph, x, pos, 10.0)
    w = conv.edge_msg.weight.detach().clone()
    del conv.edge_msg
    plain, alpha = dense_gat(conv, graph, x, pos, 10.0, return_attention=True)
    b, i = 1, 3  # one node of one sample, by hand
    src, dst = graph.edge_index
    nbrs = src[dst == i]
    expected = torch.zeros(2, 8)
    w_h = w.view(2, 8, 2)
    for h in range(2):
        for j in nbrs.tolist():
            expected[h] += alpha[b, h, i, j] * (w_h[h] @ (10.0 * (pos[b, j] - pos[b, i])))
        loop = 10.0 * (pos[b, nbrs].mean(0) - pos[b, i])
        expected[h] += alpha[b, h, i, i] * (w_h[h] @ loop)
    torch.testing.assert_close((with_msg - plain)[b, i], expected.reshape(16), atol=1e-5,
                               rtol=1e-5)


@pytest.mark.parametrize("edge_messages", [False, True])
def test_dense_gat_gradients_equal_pyg_gatconv(rng, edge_messages):
    # to 1e-5 of each gradient's largest element: with edge messages they reach 1e5, where
    # float32's rounding alone exceeds a fixed tolerance
    conv, graph, x, pos = _case(rng, 2, True, edge_messages=edge_messages)
    grads = []
    for fn in (dense_gat, reference_gat):
        conv.zero_grad()
        xg, pg = x.clone().requires_grad_(), pos.clone().requires_grad_()
        (fn(conv, graph, xg, pg, 10.0) ** 2).sum().backward()
        grads.append([xg.grad, pg.grad] + [p.grad.clone() for p in conv.parameters()])
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, atol=1e-5 * float(b.abs().max()), rtol=1e-4)


def test_attention_is_a_distribution_over_each_nodes_neighbours_and_itself(rng):
    conv, graph, x, pos = _case(rng, 2, True)
    _, alpha = dense_gat(conv, graph, x, pos, 10.0, return_attention=True)
    torch.testing.assert_close(alpha.sum(-1), torch.ones(alpha.shape[:-1]))
    off_graph = torch.isinf(graph.mask)
    assert torch.all(alpha[..., off_graph] == 0)
    assert torch.all(alpha[..., ~off_graph] > 0)


@pytest.mark.parametrize("keys", [
    {}, {"gat_layers": 2}, {"edge_messages": True},
    {"gat_layers": 3, "edge_messages": True, "critic_head": "shared", "actor_head": "shared"},
    {"pooling": "moments", "actor_head": "shared"}])
def test_the_fused_actor_critic_path_equals_two_gatconv_calls(rng, keys):
    from codesign_ros.policies import PolicyConfig, make_actor_critic
    body = random_body((5, 5), rng)
    fast = make_actor_critic("gat-local", body, "Thrower-v0", PolicyConfig(**keys), seed=1)
    slow = make_actor_critic("gat-local", body, "Thrower-v0",
                             PolicyConfig(fast_gat=False, **keys), seed=1)
    obs = torch.randn(8, fast.graph.num_nodes, fast.node_dim)
    for a, b in zip(fast(obs), slow(obs)):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(fast.actor(obs), slow.actor(obs), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(fast.critic(obs), slow.critic(obs), atol=1e-5, rtol=1e-5)


def test_moment_pooling_weights_each_embedding_by_its_nodes_rest_position(rng):
    from codesign_ros.envs import EDGE_SCALE
    from codesign_ros.policies import PolicyConfig, make_actor_critic
    body = random_body((5, 5), rng)
    model = make_actor_critic("gat-local", body, "Thrower-v0", PolicyConfig(pooling="moments"),
                              seed=1)
    n = model.graph.num_nodes
    rest = model.graph_info.rest_positions() * EDGE_SCALE
    r = torch.as_tensor(rest - rest.mean(axis=0), dtype=torch.float32)     # [N, 2] voxels
    h = torch.randn(4, n, 64)
    g = model._pool(h)
    assert g.shape == (4, 3 * 64)
    torch.testing.assert_close(g[:, :64], h.mean(dim=1))                  # the paper's g
    torch.testing.assert_close(g[:, 64:128], (h * r[:, 0, None]).mean(dim=1))
    torch.testing.assert_close(g[:, 128:], (h * r[:, 1, None]).mean(dim=1))
    # the body-mean-zero part of a node signal, which the plain mean cancels, survives:
    # embeddings that grow with the node's rest x give a nonzero x-moment and a zero mean
    tilt = r[:, 0, None].expand(n, 64).unsqueeze(0)
    assert torch.allclose(model._pool(tilt)[:, :64], torch.zeros(64), atol=1e-6)
    assert (model._pool(tilt)[:, 64:128] > 0.1).all()
    # nothing but the log-std and the output rows depends on the body: weights transfer
    other = make_actor_critic("gat-local", random_body((5, 5), rng), "Thrower-v0",
                              PolicyConfig(pooling="moments"), seed=1)
    for name in ("actor_body", "critic_body", "critic_out"):
        assert all(a.shape == b.shape for a, b in zip(getattr(model, name).parameters(),
                                                       getattr(other, name).parameters()))
    assert "pool_weights" not in model.state_dict()
