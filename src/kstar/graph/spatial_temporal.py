"""The spatial-temporal robot graph G_ST of KStar Diffuser (paper Sec. 3.2, Eq. 2-3; appendix B.2).

Spatial graph G_S (one per step): a node per joint of both arms, an edge between consecutive joints
of each chain (``panda_pair``: 14 nodes, 12 edges; ``aloha``: 12 nodes, 10 edges).

Spatial-temporal graph G_ST: T copies of G_S (step 0 = oldest, step T-1 = current) plus temporal
edges E' linking the same joint across steps. ``temporal="all_pairs"`` is Eq. 3 (every pair of
steps, ``n * T(T-1)/2`` edges); ``"consecutive"`` links only t and t+1 (``n * (T-1)``). For T = 3:

| robot      | nodes | spatial edges | temporal (all pairs) | temporal (consecutive) |
|------------|-------|---------------|----------------------|------------------------|
| panda_pair | 42    | 36            | 42                   | 28                     |
| aloha      | 36    | 30            | 36                   | 24                     |

(The paper's appendix gives 33 or 36 edges for 42 nodes; neither count is consistent with its
Eq. 3, so kstar follows the equation.) Edges are undirected; ``edge_index`` holds both directions.

Node features f_i (D_f = 3 + m + 2): the joint's world coordinate normalised by the workspace box to
[-1, 1] (f^JC), its Euclidean distances in metres to every joint of the same step (f^JD, m values,
zero on the diagonal), and the one-hot arm label (f^BL: left = [1, 0], right = [0, 1]).
"""

from __future__ import annotations

import warnings
from typing import Literal

import torch

from kstar.exceptions import ShapeError
from kstar.robots import BimanualRobot

TemporalMode = Literal["all_pairs", "consecutive"]


class SpatialTemporalGraph:
    """Topology and node features of G_ST for one robot and history length T."""

    def __init__(self, robot: BimanualRobot, history: int = 3, temporal: TemporalMode = "all_pairs"):
        if history < 1:
            raise ValueError(f"history must be at least 1 (the current step), got {history}")
        if temporal not in ("all_pairs", "consecutive"):
            raise ValueError(f"temporal must be 'all_pairs' or 'consecutive', got {temporal!r}")
        self.robot = robot
        self.history = history
        self.temporal = temporal
        self.nodes_per_step = robot.n_joints
        self.spatial_edges_per_step = list(robot.spatial_edges)
        m, t_steps = self.nodes_per_step, history
        spatial = [(t * m + i, t * m + j) for t in range(t_steps) for i, j in self.spatial_edges_per_step]
        if temporal == "all_pairs":
            step_pairs = [(a, b) for a in range(t_steps) for b in range(a + 1, t_steps)]
        else:
            step_pairs = [(a, a + 1) for a in range(t_steps - 1)]
        temporal_edges = [(a * m + j, b * m + j) for a, b in step_pairs for j in range(m)]
        self.spatial_edges = spatial
        self.temporal_edges = temporal_edges
        undirected = torch.tensor(spatial + temporal_edges, dtype=torch.long).reshape(-1, 2).T
        self.edge_index = torch.cat([undirected, undirected.flip(0)], dim=1)  # [2, 2E]
        arm = torch.as_tensor(robot.arm_index, dtype=torch.long)
        self.arm_onehot = torch.nn.functional.one_hot(arm, 2)  # [m, 2]
        self._bounds = torch.as_tensor(robot.workspace_bounds, dtype=torch.float64)
        self._batched: dict[tuple, torch.Tensor] = {}

    @property
    def num_nodes(self) -> int:
        return self.history * self.nodes_per_step

    @property
    def num_edges(self) -> int:
        """Undirected edges of G_ST (spatial + temporal)."""
        return len(self.spatial_edges) + len(self.temporal_edges)

    @property
    def node_dim(self) -> int:
        return 3 + self.nodes_per_step + 2

    def describe(self) -> dict:
        return {
            "nodes_per_step": self.nodes_per_step,
            "spatial_edges": len(self.spatial_edges_per_step),
            "history": self.history,
            "nodes": self.num_nodes,
            "temporal_mode": self.temporal,
            "temporal_edges": len(self.temporal_edges),
            "spatial_temporal_spatial_edges": len(self.spatial_edges),
            "edges": self.num_edges,
            "node_dim": self.node_dim,
        }

    # ------------------------------------------------------------------ features
    def node_features(self, joint_positions: torch.Tensor) -> torch.Tensor:
        """Node features ``[B, T*m, D_f]`` from world joint positions ``[B, T, m, 3]``."""
        m = self.nodes_per_step
        if joint_positions.ndim != 4 or joint_positions.shape[1:] != (self.history, m, 3):
            raise ShapeError(f"joint positions must be [B, {self.history}, {m}, 3], got {tuple(joint_positions.shape)}")
        b = joint_positions.shape[0]
        bounds = self._bounds.to(dtype=joint_positions.dtype, device=joint_positions.device)
        coord = 2.0 * (joint_positions - bounds[0]) / (bounds[1] - bounds[0]) - 1.0
        diff = joint_positions.unsqueeze(-2) - joint_positions.unsqueeze(-3)  # [B, T, m, m, 3]
        dist = diff.square().sum(-1).clamp_min(1e-18).sqrt()  # finite gradient at 0
        dist = dist * (1 - torch.eye(m, dtype=dist.dtype, device=dist.device))
        label = self.arm_onehot.to(dtype=joint_positions.dtype, device=joint_positions.device)
        label = label.expand(b, self.history, m, 2)
        return torch.cat([coord, dist, label], dim=-1).reshape(b, self.history * m, self.node_dim)

    def features_from_joints(self, joints: torch.Tensor) -> torch.Tensor:
        """Node features ``[B, T*m, D_f]`` from a joint history ``[B, T, m]`` (FK inside, batched)."""
        if joints.ndim != 3 or joints.shape[1:] != (self.history, self.nodes_per_step):
            raise ShapeError(
                f"joint history must be [B, {self.history}, {self.nodes_per_step}], got {tuple(joints.shape)}"
            )
        return self.node_features(self.robot.forward_kinematics(joints).joint_positions)

    def batch_edge_index(self, batch: int, device: torch.device | str = "cpu") -> torch.Tensor:
        """``edge_index [2, B*2E]`` of B disjoint copies of G_ST (node ids offset by ``b * T*m``)."""
        offsets = torch.arange(batch, dtype=torch.long).repeat_interleave(self.edge_index.shape[1])
        return (self.edge_index.repeat(1, batch) + offsets * self.num_nodes).to(device)

    def batch_adjacency(
        self, batch: int, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32
    ) -> torch.Tensor:
        """GCN-normalised adjacency with self-loops (Kipf & Welling, D^-1/2 (A+I) D^-1/2) of B copies.

        A sparse CSR ``[B*N, B*N]`` tensor for ``GCNConv(normalize=False)``: the same operator as
        ``GCNConv``'s default normalisation of :meth:`batch_edge_index`, computed once per batch size,
        device and dtype (about 10x faster per layer on a CPU).
        """
        key = (batch, str(device), dtype)
        if key not in self._batched:
            from torch_geometric.nn.conv.gcn_conv import gcn_norm  # a slow import, only where a model runs

            n = batch * self.num_nodes
            edges, weight = gcn_norm(self.batch_edge_index(batch), None, n, add_self_loops=True)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # torch's "sparse CSR is beta" notes
                adj_t = torch.sparse_coo_tensor(edges.flip(0), weight.to(dtype), (n, n)).coalesce()
                adj_t = adj_t.to_sparse_csr().to(device)
            self._batched = {key: adj_t}  # keep only the latest size
        return self._batched[key]
