"""A batched dense form of PyG's GATConv for one fixed body graph, and the reference call.

A robot's graph never changes during its training, so a batch of B observations is B copies of
one graph with different node features. GATConv (v1, with edge features) computes, per head h,
for a target node i, its in-neighbours j and a self-loop:

    x'_i     = W x_i                                              W: [H*C, F]
    l_ij     = LeakyReLU_0.2( a_src . x'_j + a_dst . x'_i + a_edge . (W_e e_ji) )
    alpha_ij = softmax_j(l_ij)
    out_i    = sum_j alpha_ij x'_j  (+ bias; heads concatenated or averaged)

where the self-loop's edge feature is the mean of node i's incoming edge features (PyG's
``fill_value='mean'``). Our edge features are scaled position offsets, e_ji = s (p_j - p_i), so
with q = p (W_e^T a_edge) [B, N, H] the edge term is s (q_j - q_i), and the self-loop's term is
s (mean_{j in N(i)} q_j - q_i). Writing u = a_src.x' + s q and v = a_dst.x' - s q,

    l_ij = LeakyReLU(u_j + v_i)                     on every edge j -> i
    l_ii = LeakyReLU(u_i + v_i + s (mean_in q - q)_i)

so the logits are one broadcast sum [B, H, N, N] plus a diagonal, masked to the graph's edges
(-inf elsewhere): no gathers or scatters. a_src.x' = x (W^T a_src) is folded into one [F, H]
matrix. ``reference_gat`` calls GATConv on the same batch as one disjoint graph; tests hold the
two equal in value and gradient.

``GATLayer`` holds a GATConv's parameters under GATConv's names, drawn from the RNG exactly as
GATConv draws them (tested), without importing PyG: PyG pulls in torch._dynamo, about 1.4 s of
every node process's start. PyG is imported only by ``reference_gat``.

Edge messages (``PolicyConfig.edge_messages``; not in GATConv or the paper): a layer may carry a
linear map ``edge_msg`` (W_m: [H*C, 2]) so that each message also carries its edge's offset,

    out_i    = sum_j alpha_ij (x'_j + W_m e_ji)

Since the alpha_ij of node i sum to 1 and e_ji = s (p_j - p_i) (the self-loop's: s (m_i - p_i),
m_i the mean in-neighbour position), the added term is, per head,

    s W_m [ (alpha p)_i - p_i + alpha_ii (m_i - p_i) ]

one more [N, N] x [N, 2] product. ``reference_gat`` adds it edge by edge from GATConv's own
attention weights.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def _glorot(param: Tensor) -> None:
    """PyG's ``inits.glorot``: uniform in +-sqrt(6 / (fan of the last two dims))."""
    bound = math.sqrt(6.0 / (param.size(-2) + param.size(-1)))
    with torch.no_grad():
        param.uniform_(-bound, bound)


class GATLayer(nn.Module):
    """The parameters of ``GATConv(in_dim, channels, heads, edge_dim=2)``, for ``dense_gat``.

    Names and shapes are GATConv's (``lin.weight``, ``att_src``, ``att_dst``,
    ``lin_edge.weight``, ``att_edge``, ``bias``), so weight files need no conversion, and they
    are registered and drawn in GATConv's order: PyG's Linear draws its glorot weight when built
    and GATConv's ``reset_parameters`` draws it again, so ``lin`` and ``lin_edge`` are drawn
    twice. The same seed gives the same values as GATConv.
    """

    negative_slope = 0.2

    def __init__(self, in_dim: int, channels: int, heads: int, concat: bool = True,
                 edge_dim: int = 2):
        super().__init__()
        self.in_channels, self.out_channels, self.heads = in_dim, channels, heads
        self.concat, self.edge_dim = concat, edge_dim
        width = heads * channels
        self.lin = torch.nn.utils.skip_init(nn.Linear, in_dim, width, bias=False)
        _glorot(self.lin.weight)
        self.att_src = nn.Parameter(torch.empty(1, heads, channels))
        self.att_dst = nn.Parameter(torch.empty(1, heads, channels))
        self.lin_edge = torch.nn.utils.skip_init(nn.Linear, edge_dim, width, bias=False)
        _glorot(self.lin_edge.weight)
        self.att_edge = nn.Parameter(torch.empty(1, heads, channels))
        self.bias = nn.Parameter(torch.empty(width if concat else channels))
        for param in (self.lin.weight, self.lin_edge.weight, self.att_src, self.att_dst,
                      self.att_edge):  # GATConv.reset_parameters
            _glorot(param)
        with torch.no_grad():
            self.bias.zero_()

    def as_gatconv(self):
        """Return a PyG GATConv that shares this layer's parameters (for ``reference_gat``)."""
        from torch_geometric.nn import GATConv
        with torch.random.fork_rng(devices=[]):
            conv = GATConv(self.in_channels, self.out_channels, heads=self.heads,
                           concat=self.concat, edge_dim=self.edge_dim)
        conv.lin.weight, conv.lin_edge.weight = self.lin.weight, self.lin_edge.weight
        conv.att_src, conv.att_dst, conv.att_edge = self.att_src, self.att_dst, self.att_edge
        conv.bias = self.bias
        if hasattr(self, "edge_msg"):
            conv.edge_msg = self.edge_msg
        return conv


class FixedGraph(torch.nn.Module):
    """Buffers of one graph: its edges, the additive attention mask and in-edge averaging."""

    def __init__(self, edge_index: Tensor, num_nodes: int):
        super().__init__()
        edge_index = torch.as_tensor(edge_index, dtype=torch.long)
        if (edge_index[0] == edge_index[1]).any():
            raise ValueError("the body graph must not contain self-loops")
        src, dst = edge_index
        n = int(num_nodes)
        self.num_nodes = n
        self.register_buffer("edge_index", edge_index, persistent=False)
        mask = torch.full((n, n), float("-inf"))
        mask[dst, src] = 0.0
        mask.fill_diagonal_(0.0)
        self.register_buffer("mask", mask, persistent=False)           # [N(dst), N(src)]
        adj = torch.zeros(n, n)
        adj[dst, src] = 1.0
        self.register_buffer("mean_in", adj / adj.sum(1, keepdim=True).clamp(min=1),
                             persistent=False)                          # row i averages N(i)


def edge_features(graph: FixedGraph, pos: Tensor, scale: float) -> Tensor:
    """e_ji = scale (p_j - p_i) for every edge j -> i: pos [B, N, 2] -> [B, E, 2]."""
    src, dst = graph.edge_index
    return (pos[:, src] - pos[:, dst]) * scale


def dense_gat(conv, graph: FixedGraph, x: Tensor, pos: Tensor, scale: float,
              return_attention: bool = False):
    """GATConv on B copies of one graph with edge features scale * (p_j - p_i).

    ``conv`` is a GATLayer or a PyG GATConv (anything with their parameters).

    x [B, N, F], pos [B, N, 2] -> [B, N, H*C] (concat) or [B, N, C]. With ``return_attention``
    also the attention alpha [B, H, N(dst), N(src)] (zero off the graph).
    """
    return _dense(conv.lin.weight, conv.att_src, conv.att_dst, conv.lin_edge.weight,
                  conv.att_edge, conv.heads, conv.out_channels, conv.concat, conv.bias,
                  conv.negative_slope, graph, x, pos, scale, return_attention,
                  _edge_msg(conv))


def _edge_msg(conv) -> Tensor | None:
    """W_m [H*C, 2] of a layer with edge messages, else None."""
    msg = getattr(conv, "edge_msg", None)
    return None if msg is None else msg.weight


def dense_gat_pair(first, second, graph: FixedGraph, x: Tensor, pos: Tensor,
                   scale: float) -> tuple[Tensor, Tensor]:
    """Run two GATConv layers of the same shape on the same inputs, as one layer.

    The two are the actor's and the critic's; the one layer has both sets of heads: heads are
    independent, so this is exact and halves the number of tensor operations. Returns what
    dense_gat returns for each.
    """
    if not (first.concat and second.concat and first.heads == second.heads
            and first.out_channels == second.out_channels):
        raise ValueError("dense_gat_pair needs two concatenating GATConv of the same shape")
    if (_edge_msg(first) is None) != (_edge_msg(second) is None):
        raise ValueError("dense_gat_pair needs both layers with edge messages or neither")
    h, c = first.heads, first.out_channels
    w_msg = None if _edge_msg(first) is None else torch.cat([_edge_msg(first),
                                                              _edge_msg(second)])
    out = _dense(torch.cat([first.lin.weight, second.lin.weight]),
                 torch.cat([first.att_src, second.att_src], 1),
                 torch.cat([first.att_dst, second.att_dst], 1),
                 torch.cat([first.lin_edge.weight, second.lin_edge.weight]),
                 torch.cat([first.att_edge, second.att_edge], 1),
                 2 * h, c, True, torch.cat([first.bias, second.bias]),
                 first.negative_slope, graph, x, pos, scale, False, w_msg)
    return out[..., : h * c], out[..., h * c:]


def _dense(w, att_src, att_dst, w_edge, att_edge, heads, ch, concat, bias, slope,
           graph, x, pos, scale, return_attention, w_msg=None):
    b, n, _ = x.shape                                                   # w: [H*C, F]
    att = torch.cat([att_src, att_dst], 0).view(2, heads, ch, 1)
    w_att = (w.view(1, heads, ch, -1) * att).sum(2)                     # [2, H, F]
    c_edge = (w_edge.view(heads, ch, -1) * att_edge.view(heads, ch, 1)).sum(1)   # [H, 2]
    h = (x @ w.t()).view(b, n, heads, ch).transpose(1, 2)               # [B, H, N, C]
    a_src = x @ w_att[0].t()                                            # [B, N, H]
    a_dst = x @ w_att[1].t()
    q = (pos @ c_edge.t()) * scale                                      # [B, N, H]
    u = (a_src + q).transpose(1, 2)                                     # [B, H, N]
    v = (a_dst - q).transpose(1, 2)
    loop = (graph.mean_in @ q - q).transpose(1, 2)                      # [B, H, N]
    logits = u.unsqueeze(2) + v.unsqueeze(3)                            # [B, H, dst, src]
    # the self-loops' term and the mask added in place: the same values as adding
    # diag_embed(loop) and the mask as new tensors, with two [B, H, N, N] tensors fewer
    logits.diagonal(dim1=-2, dim2=-1).add_(loop)
    logits = F.leaky_relu(logits, slope).add_(graph.mask)
    alpha = torch.softmax(logits, dim=-1)
    out = alpha @ h                                                     # [B, H, N, C]
    if w_msg is not None:
        p = pos.unsqueeze(1)                                            # [B, 1, N, 2]
        self_w = torch.diagonal(alpha, dim1=-2, dim2=-1).unsqueeze(-1)  # [B, H, N, 1]
        off = (alpha @ p - p + self_w * (graph.mean_in @ pos - pos).unsqueeze(1)) * scale
        out = out + off @ w_msg.view(heads, ch, 2).transpose(1, 2)      # [B, H, N, C]
    out = out.transpose(1, 2)                                           # [B, N, H, C]
    out = out.reshape(b, n, heads * ch) if concat else out.mean(dim=2)
    if bias is not None:
        out = out + bias
    return (out, alpha) if return_attention else out


def reference_gat(conv, graph: FixedGraph, x: Tensor, pos: Tensor, scale: float) -> Tensor:
    """Compute dense_gat through PyG's GATConv: the batch as one disjoint graph of B*N nodes.

    ``conv`` is a GATConv, or a GATLayer (run as the GATConv that shares its parameters).
    """
    if isinstance(conv, GATLayer):
        conv = conv.as_gatconv()
    b, n, f = x.shape
    e = graph.edge_index.shape[1]
    offsets = (torch.arange(b) * n).repeat_interleave(e)
    big_index = graph.edge_index.repeat(1, b) + offsets
    edge_attr = edge_features(graph, pos, scale).reshape(b * e, -1)
    w_msg = _edge_msg(conv)
    if w_msg is None:
        return conv(x.reshape(b * n, f), big_index, edge_attr).view(b, n, -1)
    out, (index, alpha) = conv(x.reshape(b * n, f), big_index, edge_attr,
                               return_attention_weights=True)
    # each edge's offset, the self-loops' the mean of the node's incoming offsets (as GATConv)
    sums = torch.zeros_like(edge_attr[:b * n]).index_add_(0, big_index[1], edge_attr)
    deg = torch.zeros(b * n).index_add_(0, big_index[1], torch.ones(b * e)).clamp(min=1)
    src, dst = index
    offset = torch.where((src == dst).unsqueeze(-1), (sums / deg.unsqueeze(-1))[dst],
                         (pos.reshape(b * n, 2)[src] - pos.reshape(b * n, 2)[dst]) * scale)
    heads, ch = conv.heads, conv.out_channels
    msg = (offset @ w_msg.t()).view(-1, heads, ch) * alpha.unsqueeze(-1)      # [E', H, C]
    extra = msg.new_zeros(b * n, heads, ch).index_add_(0, dst, msg)
    extra = extra.reshape(b * n, heads * ch) if conv.concat else extra.mean(dim=1)
    return (out + extra).view(b, n, -1)
