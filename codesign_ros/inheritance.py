"""Inheritance of a parent's trained controller by a mutated child.

MapWeights (the paper's Algorithm 2), for GAT actor-critics. Let the parent have actuators
P_1..P_Ap and the child C_1..C_Ac, each identified by its voxel cell (row, col) on the shared grid.

    1. child  <- a fresh actor-critic for the child body (seeded)
    2. copy GAT layers (every round) and MLP hidden layers whole (their shapes do not depend on
       the body)
    3. for each child actuator k whose cell holds a parent actuator m:
           actor_out.weight[k, :] <- parent actor_out.weight[m, :]    (``rows`` head only)
           actor_out.bias[k]      <- parent actor_out.bias[m]         (``rows`` head only)
           log_std[k]             <- parent log_std[m]
       child actuators with no parent counterpart keep their fresh random rows; parent
       actuators absent in the child are dropped. The ``shared`` head's output layer serves
       every actuator, so it is copied whole.
    4. copy the critic whole (its output is one value for any body, either critic head)
    5. the observation normaliser: per channel (``node_norm: channel``) it is copied whole; per
       node (``node``) child node i takes the statistics of its parent node
       (graph.node_correspondence, by grid position) and unmatched nodes start fresh.

MLP transfer (Harada & Iba 2024; method ``mlp-transfer``). The first layer of the actor and of the
critic reads the flat observation [task features | x_0..x_{N-1} | y_0..y_{N-1} | task features]
(envs.ObsLayout). For W1 [H, D_child]:

    W1[:, task columns]     <- parent W1[:, task columns]         one to one
    W1[:, x_i], W1[:, y_i]  <- parent W1[:, x_j], parent W1[:, y_j]   for child node i matched to
                                                                     parent node j by grid position
    unmatched child nodes keep their fresh columns; the bias b1 and all hidden layers are copied;
    actor output rows and log-std by actuator cell as above; the critic's output layer whole.
    The observation normaliser is mapped column by column exactly as W1's columns are: matched
    columns keep the parent's mean, variance and sample count, new ones start fresh. (Harada &
    Iba do not say what happens to it; a fresh normaliser would make even a child with its
    parent's own body act differently, since W1 was trained on normalised inputs.)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .envs import describe
from .graph import actuator_correspondence, build_graph, node_correspondence
from .morphology import as_body
from .policies import ActorCritic, GATActorCritic, MLPActorCritic, make_actor_critic


@dataclass(frozen=True)
class Mapping:
    """How child parts were matched to the parent: -1 where the child part is new."""

    nodes: np.ndarray      # [N_child]
    actuators: np.ndarray  # [A_child]


def _copy_rows(dst: torch.Tensor, src: torch.Tensor, match: np.ndarray) -> None:
    keep = np.flatnonzero(match >= 0)
    if len(keep):
        dst[torch.as_tensor(keep)] = src[torch.as_tensor(match[keep])]


def _copy_module(dst: torch.nn.Module, src: torch.nn.Module) -> None:
    dst.load_state_dict(src.state_dict())


def _map_actor_outputs(child: ActorCritic, parent: ActorCritic, act_match: np.ndarray) -> None:
    _copy_rows(child.actor_out.weight, parent.actor_out.weight, act_match)
    _copy_rows(child.actor_out.bias, parent.actor_out.bias, act_match)
    _copy_rows(child.log_std, parent.log_std, act_match)


def flat_column_map(child_layout, parent_layout, node_match: np.ndarray) -> np.ndarray:
    """Return, for each column of the child's flat observation, a parent column or -1.

    The parent column is the one with the same meaning: task columns one to one, x/y columns of
    matched nodes. Shape [D_child].
    """
    cols = np.full(child_layout.dim, -1, dtype=np.int64)
    cols[child_layout.task_columns()] = parent_layout.task_columns()
    for i, j in enumerate(node_match):
        if j >= 0:
            cols[child_layout.x_column(i)] = parent_layout.x_column(j)
            cols[child_layout.y_column(i)] = parent_layout.y_column(j)
    return cols


def _map_first_layer(dst: torch.nn.Linear, src: torch.nn.Linear, columns: np.ndarray) -> None:
    _copy_rows(dst.weight.T, src.weight.T, columns)
    dst.bias.copy_(src.bias)


def _map_normalizer(dst, src, match: np.ndarray) -> None:
    """Copy the parent normaliser's statistics into the child's along the first axis.

    Statistics of element i of the normaliser's first axis <- the parent's match[i]; fresh
    where match[i] is -1.
    """
    for name in ("mean", "var", "count"):
        _copy_rows(getattr(dst, name), getattr(src, name), match)
    new = np.flatnonzero(match < 0)
    if len(new):
        dst.reset_elements(torch.as_tensor(new))


def map_weights(parent_actor_critic: ActorCritic, parent_body, child_body, task: str,
                seed: int | None = None, return_mapping: bool = False):
    """Return the child's initial actor-critic, inherited from the parent's (module docstring).

    GAT parents get MapWeights, MLP parents the Harada & Iba transfer. ``seed`` fixes the fresh
    rows of new actuators (and new MLP input columns).
    """
    parent = parent_actor_critic
    parent_body, child_body = as_body(parent_body), as_body(child_body)
    if parent.body != parent_body:
        raise ValueError("parent_body is not the body the parent actor-critic was built for")
    if parent_body.shape != child_body.shape:
        raise ValueError(f"parent and child bodies must share a grid: {parent_body.shape} vs "
                         f"{child_body.shape}")
    if parent.task != task:
        raise ValueError(f"the parent was trained on {parent.task}, not {task}")
    # 1. a fresh actor-critic for the child body (seeded); the node and actuator maps by cell
    child = make_actor_critic(parent.method, child_body, task, parent.config, seed=seed)
    g_parent, g_child = build_graph(parent_body), build_graph(child_body)
    mapping = Mapping(nodes=node_correspondence(g_child, g_parent),
                      actuators=actuator_correspondence(g_child, g_parent))
    with torch.no_grad():
        if isinstance(parent, GATActorCritic):
            # 2. GAT layers and MLP hidden layers whole; 4. the critic whole
            for name in GATActorCritic.BODY_FREE:
                if hasattr(parent, name):
                    _copy_module(getattr(child, name), getattr(parent, name))
            # 5. the observation normaliser
            if parent.per_node:
                _map_normalizer(child.obs_norm, parent.obs_norm, mapping.nodes)
            else:
                _copy_module(child.obs_norm, parent.obs_norm)
            # 3. output rows of matched actuators (new ones keep fresh rows, removed ones go)
            if parent.shared_head:
                _copy_module(child.actor_out, parent.actor_out)
                _copy_rows(child.log_std, parent.log_std, mapping.actuators)
            else:
                _map_actor_outputs(child, parent, mapping.actuators)
        elif isinstance(parent, MLPActorCritic):
            lay_c, _, _ = describe(task, child_body)
            lay_p, _, _ = describe(task, parent_body)
            columns = flat_column_map(lay_c, lay_p, mapping.nodes)
            for name in ("actor_body", "critic_body"):
                dst, src = getattr(child, name), getattr(parent, name)
                _map_first_layer(dst[0], src[0], columns)
                for layer_dst, layer_src in list(zip(dst, src))[1:]:
                    _copy_module(layer_dst, layer_src)
            _copy_module(child.critic_out, parent.critic_out)
            _map_normalizer(child.obs_norm, parent.obs_norm, columns)
            _map_actor_outputs(child, parent, mapping.actuators)
        else:
            raise TypeError(f"cannot inherit from {type(parent).__name__}")
    return (child, mapping) if return_mapping else child
