"""The GCN encoder of the spatial-temporal graph (paper Sec. 3.2; appendix B.2: 4 layers, hidden 128).

:class:`GCNEncoder` runs torch_geometric ``GCNConv`` layers (ReLU between them) over a batch of G_ST
graphs and returns the last layer's node features H_G ``[B, T*m, hidden]``.
:class:`RobotGraphEncoder` goes from a joint history ``[B, T, m]`` to H_G: FK, node features, GCN.
"""

from __future__ import annotations

import torch
from torch import nn

from kstar.graph.spatial_temporal import SpatialTemporalGraph


class GCNEncoder(nn.Module):
    """``layers`` GCNConv layers with ReLU between them; the last layer's output is H_G."""

    def __init__(self, in_dim: int, hidden: int = 128, layers: int = 4, normalize: bool = False):
        super().__init__()
        if layers < 1:
            raise ValueError(f"a GCN needs at least 1 layer, got {layers}")
        from torch_geometric.nn import GCNConv  # here, not at import: torch_geometric takes seconds to import

        dims = [in_dim] + [hidden] * layers
        self.convs = nn.ModuleList(GCNConv(a, b, normalize=normalize) for a, b in zip(dims[:-1], dims[1:], strict=True))
        self.hidden = hidden

    def forward(self, x: torch.Tensor, edge_index: torch.Tensor) -> torch.Tensor:
        """``x [B, N, D]`` and the batched graph over ``B*N`` nodes -> ``[B, N, hidden]``.

        ``edge_index`` is what ``GCNConv`` takes: with ``normalize=False`` (the default here) the
        pre-normalised sparse adjacency of :meth:`SpatialTemporalGraph.batch_adjacency`; with
        ``normalize=True`` a plain ``[2, E]`` edge index.
        """
        b, n, _ = x.shape
        h = x.reshape(b * n, -1)
        for i, conv in enumerate(self.convs):
            h = conv(h, edge_index)
            if i < len(self.convs) - 1:
                h = torch.relu(h)
        return h.reshape(b, n, self.hidden)


class RobotGraphEncoder(nn.Module):
    """Joint history ``[B, T, m]`` -> H_G ``[B, T*m, hidden]`` (graph construction + GCN)."""

    def __init__(self, graph: SpatialTemporalGraph, hidden: int = 128, layers: int = 4):
        super().__init__()
        self.graph = graph
        self.gcn = GCNEncoder(graph.node_dim, hidden, layers)

    def forward(self, joints: torch.Tensor) -> torch.Tensor:
        dtype = self.gcn.convs[0].lin.weight.dtype
        feats = self.graph.features_from_joints(joints).to(dtype)
        return self.gcn(feats, self.graph.batch_adjacency(joints.shape[0], joints.device, dtype))
