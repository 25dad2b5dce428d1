"""Actor-critic controllers: GAT over the body graph (the paper's) and the MLP baseline (EvoGym's).

GAT actor-critic (methods ``gat-local`` and ``gat-global``), for a body with N nodes and A
actuators and node features x [B, N, F] (graph.py / envs.py):

    x_n   = clip((x - mu) / sigma, -10, 10)            running per-channel normalisation
    x_n   = mean_nodes(x_n) on every node               (gat-global only)
    h     = tanh(GATConv(x_n, edges, e))                [B, N, H*C], e = edge offsets in voxels
    g     = mean_nodes(h)                               [B, H*C]
    actor = Linear_A(tanh MLP(g))  -> Gaussian mean     [B, A], log-std [A] state-free
    critic= Linear_1(tanh MLP'(g)) -> value             [B]

Everything but the two output layers and the log-std is independent of the body, which is what
MapWeights (inheritance.py) exploits. The actor and critic have separate GAT layers and MLPs.

MLP actor-critic (``mlp`` and ``mlp-transfer``), as EvoGym's PPO baseline: the flat EvoGym
observation, running normalisation, two tanh layers of 64 for the actor and for the critic.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch.nn.functional as F
import torch
from torch import Tensor, nn
from torch_geometric.nn import GATConv

from .envs import EDGE_SCALE, describe
from .gat import FixedGraph, dense_gat, dense_gat_pair, reference_gat
from .graph import build_graph
from .morphology import check_body

METHODS = ("gat-local", "gat-global", "mlp-transfer", "mlp")


class UnknownMethodError(ValueError):
    pass


def check_method(method: str) -> str:
    if method not in METHODS:
        raise UnknownMethodError(f"unknown method {method!r}; methods are: {', '.join(METHODS)}")
    return method


@dataclass(frozen=True)
class PolicyConfig:
    """Sizes of the controllers. The same for every robot of a run, so weights transfer."""

    hidden: tuple[int, ...] = (64, 64)
    """widths of the tanh MLP layers (the GAT's head and the MLP baseline alike)"""
    gat_channels: int = 32
    """output channels per attention head"""
    gat_heads: int = 2
    """attention heads, concatenated"""
    log_std_init: float = 0.0
    """initial log standard deviation of every action"""
    fast_gat: bool = True
    """use the batched dense GAT (gat.py); False runs PyG's GATConv (the reference)"""


class RunningNorm(nn.Module):
    """Running mean and variance over the last dimension (parallel Welford), like VecNormalize."""

    def __init__(self, dim: int, clip: float = 10.0, eps: float = 1e-8):
        super().__init__()
        self.clip, self.eps = clip, eps
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: Tensor) -> None:
        x = x.reshape(-1, x.shape[-1]).double()
        n = x.shape[0]
        b_mean, b_var = x.mean(0), x.var(0, unbiased=False)
        delta, total = b_mean - self.mean, self.count + n
        m2 = self.var * self.count + b_var * n + delta.pow(2) * self.count * n / total
        self.mean += delta * n / total
        self.var.copy_(m2 / total)
        self.count.fill_(total)

    def forward(self, x: Tensor) -> Tensor:
        z = (x - self.mean.float()) / torch.sqrt(self.var.float() + self.eps)
        return z.clamp(-self.clip, self.clip)


def _mlp(in_dim: int, hidden: tuple[int, ...]) -> nn.Sequential:
    layers, d = [], in_dim
    for w in hidden:
        lin = nn.Linear(d, w)
        nn.init.orthogonal_(lin.weight, gain=np.sqrt(2))
        nn.init.zeros_(lin.bias)
        layers += [lin, nn.Tanh()]
        d = w
    return nn.Sequential(*layers)


def _head(in_dim: int, out_dim: int, gain: float) -> nn.Linear:
    lin = nn.Linear(in_dim, out_dim)
    nn.init.orthogonal_(lin.weight, gain=gain)
    nn.init.zeros_(lin.bias)
    return lin


class ActorCritic(nn.Module):
    """Common interface PPO uses. ``obs_kind`` is 'flat' ([B, D]) or 'graph' ([B, N, F])."""

    obs_kind: str
    method: str

    def __init__(self, method: str, task: str, body: np.ndarray, num_actuators: int,
                 config: PolicyConfig):
        super().__init__()
        self.method, self.task, self.config = method, task, config
        self.body = np.array(body, dtype=np.int64)
        self.num_actuators = num_actuators
        self.log_std = nn.Parameter(torch.full((num_actuators,), float(config.log_std_init)))

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """Raw observations -> (action mean [B, A], value [B])."""
        return self.actor(obs), self.critic(obs)

    def actor(self, obs: Tensor) -> Tensor:
        """Raw observations -> action mean [B, A]."""
        raise NotImplementedError

    def critic(self, obs: Tensor) -> Tensor:
        """Raw observations -> value [B]."""
        raise NotImplementedError

    def update_normalizer(self, obs: Tensor) -> None:
        self.obs_norm.update(obs)


class MLPActorCritic(ActorCritic):
    obs_kind = "flat"

    def __init__(self, method, task, body, obs_dim: int, num_actuators: int,
                 config: PolicyConfig):
        super().__init__(method, task, body, num_actuators, config)
        self.obs_dim = obs_dim
        self.obs_norm = RunningNorm(obs_dim)
        self.actor_body = _mlp(obs_dim, config.hidden)
        self.actor_out = _head(config.hidden[-1], num_actuators, 0.01)
        self.critic_body = _mlp(obs_dim, config.hidden)
        self.critic_out = _head(config.hidden[-1], 1, 1.0)

    def actor(self, obs):
        return self.actor_out(self.actor_body(self.obs_norm(obs)))

    def critic(self, obs):
        return self.critic_out(self.critic_body(self.obs_norm(obs))).squeeze(-1)

    def forward(self, obs):
        z = self.obs_norm(obs)
        return self.actor_out(self.actor_body(z)), self.critic_out(self.critic_body(z)).squeeze(-1)


class GATActorCritic(ActorCritic):
    obs_kind = "graph"

    def __init__(self, method, task, body, node_dim: int, num_actuators: int,
                 config: PolicyConfig):
        super().__init__(method, task, body, num_actuators, config)
        self.global_mode = method == "gat-global"
        self.graph_info = build_graph(self.body)
        self.graph = FixedGraph(torch.as_tensor(self.graph_info.edge_index),
                                self.graph_info.num_nodes)
        self.node_dim = node_dim
        self.obs_norm = RunningNorm(node_dim)
        width = config.gat_channels * config.gat_heads

        def conv():
            return GATConv(node_dim, config.gat_channels, heads=config.gat_heads, edge_dim=2)

        self.actor_gat, self.critic_gat = conv(), conv()
        self.actor_body = _mlp(width, config.hidden)
        self.actor_out = _head(config.hidden[-1], num_actuators, 0.01)
        self.critic_body = _mlp(width, config.hidden)
        self.critic_out = _head(config.hidden[-1], 1, 1.0)

    def _inputs(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """Normalised node features [B, N, F] and the positions [B, N, 2] the edges use."""
        x = self.obs_norm(obs)
        if self.global_mode:
            x = x.mean(dim=1, keepdim=True).expand_as(x)
        return x, obs[..., 0:2]

    def _embed(self, conv: GATConv, x: Tensor, pos: Tensor) -> Tensor:
        gat = dense_gat if self.config.fast_gat else reference_gat
        return F.elu(gat(conv, self.graph, x, pos, EDGE_SCALE)).mean(dim=1)

    def actor(self, obs):
        x, e = self._inputs(obs)
        return self.actor_out(self.actor_body(self._embed(self.actor_gat, x, e)))

    def critic(self, obs):
        x, e = self._inputs(obs)
        return self.critic_out(self.critic_body(self._embed(self.critic_gat, x, e))).squeeze(-1)

    def forward(self, obs):
        x, pos = self._inputs(obs)
        if self.config.fast_gat:
            ha, hc = dense_gat_pair(self.actor_gat, self.critic_gat, self.graph, x, pos,
                                    EDGE_SCALE)
            ea, ec = F.elu(ha).mean(dim=1), F.elu(hc).mean(dim=1)
        else:
            ea, ec = self._embed(self.actor_gat, x, pos), self._embed(self.critic_gat, x, pos)
        mean = self.actor_out(self.actor_body(ea))
        value = self.critic_out(self.critic_body(ec))
        return mean, value.squeeze(-1)

    @torch.no_grad()
    def attention(self, obs: Tensor) -> Tensor:
        """Actor attention on each body edge j -> i, mean over heads: [B, E]."""
        x, pos = self._inputs(obs)
        _, alpha = dense_gat(self.actor_gat, self.graph, x, pos, EDGE_SCALE,
                             return_attention=True)
        src, dst = self.graph.edge_index
        return alpha.mean(dim=1)[:, dst, src]


def make_actor_critic(method: str, body, task: str, config: PolicyConfig | None = None,
                      seed: int | None = None) -> ActorCritic:
    """A freshly initialised actor-critic of ``method`` for ``body`` on ``task``.

    With ``seed`` the initial weights depend on it alone (the global torch RNG is untouched).
    """
    check_method(method)
    body = check_body(body)
    config = config or PolicyConfig()
    layout, node_dim, num_act = describe(task, body)
    with torch.random.fork_rng(devices=[]):
        if seed is not None:
            torch.manual_seed(int(seed))
        if method.startswith("gat"):
            return GATActorCritic(method, task, body, node_dim, num_act, config)
        return MLPActorCritic(method, task, body, layout.dim, num_act, config)
