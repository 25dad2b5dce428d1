import numpy as np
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
    e = torch.randn(batch, g.num_edges, 2)
    return conv, graph, x, e


def test_dense_gat_equals_pyg_gatconv(rng):
    for heads, concat in [(1, True), (2, True), (3, False)]:
        for _ in range(5):
            conv, graph, x, e = _case(rng, heads, concat)
            torch.testing.assert_close(dense_gat(conv, graph, x, e),
                                       reference_gat(conv, graph, x, e), atol=1e-5, rtol=1e-5)


def test_dense_gat_gradients_equal_pyg_gatconv(rng):
    conv, graph, x, e = _case(rng, 2, True)
    grads = []
    for fn in (dense_gat, reference_gat):
        conv.zero_grad()
        xg, eg = x.clone().requires_grad_(), e.clone().requires_grad_()
        (fn(conv, graph, xg, eg) ** 2).sum().backward()
        grads.append([xg.grad, eg.grad] + [p.grad.clone() for p in conv.parameters()])
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)


def test_attention_over_each_node_sums_to_one(rng):
    conv, graph, x, e = _case(rng, 2, True)
    _, alpha = dense_gat(conv, graph, x, e, return_attention=True)
    n = graph.num_nodes
    dst = torch.cat([graph.edge_index[1], torch.arange(n)])
    sums = torch.zeros(x.shape[0], 2, n).index_add_(2, dst, alpha)
    torch.testing.assert_close(sums, torch.ones_like(sums))
