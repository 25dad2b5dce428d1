"""A batched dense form of PyG's GATConv for a fixed graph, and the reference call of GATConv.

A robot's graph never changes during its training, so a batch of B observations of one robot is
B copies of one graph with different node and edge features. GATConv (v1, with edge features)
computes, per head h, for target node i and its in-neighbours j (plus a self-loop):

    x'_i        = W x_i                                            W: [H*C, F]
    l_ij        = LeakyReLU_0.2( a_src . x'_j + a_dst . x'_i + a_edge . (W_e e_ji) )
    alpha_ij    = softmax_j(l_ij)
    out_i       = sum_j alpha_ij x'_j   (+ bias; heads concatenated)

with the self-loop's edge feature the mean of node i's incoming edge features (PyG's
``fill_value='mean'``). The edge term is linear in e: a_edge . (W_e e) = (W_e^T a_edge) . e, so
it costs a [E, 2] x [2, H] product, and the self-loop's term is the mean of the incoming edges'
terms. ``dense_gat`` evaluates exactly this on [B, H, N, N] logits masked to the graph's edges;
``reference_gat`` calls GATConv itself on the same batch as one disjoint graph. The tests hold
the two equal.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor
from torch_geometric.nn import GATConv


class FixedGraph(torch.nn.Module):
    """Index buffers of one graph: edges plus self-loops, as flat [N*N] positions (dst, src)."""

    def __init__(self, edge_index: Tensor, num_nodes: int):
        super().__init__()
        edge_index = torch.as_tensor(edge_index, dtype=torch.long)
        if (edge_index[0] == edge_index[1]).any():
            raise ValueError("the body graph must not contain self-loops")
        src, dst = edge_index
        n = int(num_nodes)
        self.num_nodes = n
        self.register_buffer("edge_index", edge_index, persistent=False)
        loops = torch.arange(n)
        flat = torch.cat([dst * n + src, loops * n + loops])
        self.register_buffer("flat_index", flat, persistent=False)
        # [N, E]: row i averages the features of the edges that end at i (self-loop fill 'mean')
        indeg = torch.zeros(n).index_add_(0, dst, torch.ones(len(dst)))
        mean_in = torch.zeros(n, len(dst))
        mean_in[dst, torch.arange(len(dst))] = 1.0
        mean_in = mean_in / indeg.clamp(min=1).unsqueeze(1)
        self.register_buffer("mean_in", mean_in, persistent=False)


def dense_gat(conv: GATConv, graph: FixedGraph, x: Tensor, edge_attr: Tensor,
              return_attention: bool = False):
    """GATConv on B copies of one graph. x [B, N, F], edge_attr [B, E, D] -> [B, N, H*C or C].

    With ``return_attention`` also returns alpha [B, H, E + N] (edges, then self-loops).
    """
    b, n, _ = x.shape
    heads, ch = conv.heads, conv.out_channels
    h = conv.lin(x).view(b, n, heads, ch)
    a_src = (h * conv.att_src).sum(-1)                          # [B, N, H]
    a_dst = (h * conv.att_dst).sum(-1)
    w_e = conv.lin_edge.weight.view(heads, ch, -1)              # [H, C, D]
    c_edge = (w_e * conv.att_edge.view(heads, ch, 1)).sum(1)    # [H, D]
    e_term = edge_attr @ c_edge.t()                             # [B, E, H]
    loop_term = graph.mean_in @ e_term                          # [B, N, H]
    src, dst = graph.edge_index
    logits = torch.cat([a_src[:, src] + a_dst[:, dst] + e_term,
                        a_src + a_dst + loop_term], dim=1)      # [B, E+N, H]
    logits = F.leaky_relu(logits, conv.negative_slope).transpose(1, 2)  # [B, H, E+N]
    dense = logits.new_full((b, heads, n * n), float("-inf"))
    dense = dense.scatter(2, graph.flat_index.expand(b, heads, -1), logits)
    alpha = torch.softmax(dense.view(b, heads, n, n), dim=-1)   # [B, H, N(dst), N(src)]
    out = alpha @ h.transpose(1, 2)                             # [B, H, N, C]
    out = out.transpose(1, 2)
    out = out.reshape(b, n, heads * ch) if conv.concat else out.mean(dim=2)
    if conv.bias is not None:
        out = out + conv.bias
    if return_attention:
        return out, alpha.view(b, heads, n * n).gather(2, graph.flat_index.expand(b, heads, -1))
    return out


def reference_gat(conv: GATConv, graph: FixedGraph, x: Tensor, edge_attr: Tensor) -> Tensor:
    """The same computation through GATConv: the batch as one disjoint graph of B*N nodes."""
    b, n, f = x.shape
    e = graph.edge_index.shape[1]
    offsets = (torch.arange(b) * n).repeat_interleave(e)
    big_index = graph.edge_index.repeat(1, b) + offsets
    out = conv(x.reshape(b * n, f), big_index, edge_attr.reshape(b * e, -1))
    return out.view(b, n, -1)
