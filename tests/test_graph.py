"""The spatial-temporal robot graph and its GCN encoder."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch_geometric.nn import GCNConv

from kstar.exceptions import ShapeError
from kstar.graph import GCNEncoder, RobotGraphEncoder, SpatialTemporalGraph


@pytest.mark.parametrize(
    "name,temporal,expected",
    [
        ("panda_pair", "all_pairs", (14, 12, 42, 36, 42, 19)),
        ("panda_pair", "consecutive", (14, 12, 42, 36, 28, 19)),
        ("aloha", "all_pairs", (12, 10, 36, 30, 36, 17)),
        ("aloha", "consecutive", (12, 10, 36, 30, 24, 17)),
    ],
)
def test_counts(name, temporal, expected, panda_pair, aloha):
    robot = {"panda_pair": panda_pair, "aloha": aloha}[name]
    g = SpatialTemporalGraph(robot, history=3, temporal=temporal)
    got = (
        g.nodes_per_step,
        len(g.spatial_edges_per_step),
        g.num_nodes,
        len(g.spatial_edges),
        len(g.temporal_edges),
        g.node_dim,
    )
    assert got == expected
    assert g.edge_index.shape == (2, 2 * g.num_edges)
    nodes, spatial, total, st_spatial, temporal_edges, node_dim = expected
    assert g.describe() == {
        "nodes_per_step": nodes,
        "spatial_edges": spatial,
        "history": 3,
        "nodes": total,
        "temporal_mode": temporal,
        "temporal_edges": temporal_edges,
        "spatial_temporal_spatial_edges": st_spatial,
        "edges": st_spatial + temporal_edges,
        "node_dim": node_dim,
    }


def test_spatial_edges_stay_within_each_chain(panda_pair):
    edges = panda_pair.spatial_edges
    assert all(panda_pair.arm_index[i] == panda_pair.arm_index[j] and j == i + 1 for i, j in edges)
    assert (6, 7) not in edges  # no edge between the arms


def test_temporal_edges_link_the_same_joint(panda_pair):
    for temporal in ("all_pairs", "consecutive"):
        g = SpatialTemporalGraph(panda_pair, history=4, temporal=temporal)
        m = g.nodes_per_step
        steps = set()
        for a, b in g.temporal_edges:
            assert a % m == b % m and a // m != b // m
            steps.add((a // m, b // m))
        assert steps == (
            {(0, 1), (1, 2), (2, 3)}
            if temporal == "consecutive"
            else {(i, j) for i in range(4) for j in range(i + 1, 4)}
        )


def _features(graph, batch=5, seed=0):
    robot = graph.robot
    q = robot.sample_joints(batch * graph.history, np.random.default_rng(seed))
    q = torch.as_tensor(q).reshape(batch, graph.history, robot.n_joints)
    return q, graph.features_from_joints(q)


def test_node_features(panda_pair):
    g = SpatialTemporalGraph(panda_pair)
    q, f = _features(g)
    m = g.nodes_per_step
    assert f.shape == (5, 42, 19)
    dist = f[..., 3 : 3 + m].reshape(5, 3, m, m)
    torch.testing.assert_close(dist, dist.transpose(-1, -2))
    assert torch.all(dist.diagonal(dim1=-2, dim2=-1) == 0)
    pos = panda_pair.forward_kinematics(q).joint_positions
    torch.testing.assert_close(dist[1, 2, 0, 9], (pos[1, 2, 0] - pos[1, 2, 9]).norm())
    label = f[..., 3 + m :]
    assert torch.all(label[:, :, 0] == torch.as_tensor(panda_pair.arm_index == 0).repeat(3))
    assert torch.all(label.sum(-1) == 1)
    lo, hi = (torch.as_tensor(b) for b in panda_pair.workspace_bounds)
    torch.testing.assert_close(f[..., :3].reshape(5, 3, m, 3), 2 * (pos - lo) / (hi - lo) - 1)


def test_batched_features_equal_per_sample(panda_pair):
    g = SpatialTemporalGraph(panda_pair)
    q, f = _features(g, batch=4)
    for b in range(4):
        torch.testing.assert_close(f[b : b + 1], g.features_from_joints(q[b : b + 1]))


def test_fast_adjacency_equals_gcnconv_normalisation(panda_pair):
    g = SpatialTemporalGraph(panda_pair)
    torch.manual_seed(0)
    fast = GCNEncoder(g.node_dim, hidden=32, layers=2)
    plain = GCNEncoder(g.node_dim, hidden=32, layers=2, normalize=True)
    plain.load_state_dict(fast.state_dict())
    x = torch.randn(6, g.num_nodes, g.node_dim)
    torch.testing.assert_close(fast(x, g.batch_adjacency(6)), plain(x, g.batch_edge_index(6)), atol=1e-5, rtol=1e-5)
    assert isinstance(fast.convs[0], GCNConv)


def test_encoder_shapes_gradients_and_temporal_flow(panda_pair):
    torch.manual_seed(0)
    g = SpatialTemporalGraph(panda_pair)
    enc = RobotGraphEncoder(g)
    q, _ = _features(g, batch=3)
    q = q.float().requires_grad_()
    h = enc(q)
    assert h.shape == (3, 42, 128)
    h[:, -14:].sum().backward()  # current-step nodes
    assert torch.isfinite(q.grad).all()
    assert q.grad[:, 0].abs().sum() > 0, "the oldest step must reach the current step through temporal edges"
    q2 = q.detach().clone()
    q2[1] += 0.3  # another sample of the batch must not change sample 0
    torch.testing.assert_close(enc(q2)[0], h[0].detach())


def test_bad_history_shape_is_refused(panda_pair):
    g = SpatialTemporalGraph(panda_pair)
    with pytest.raises(ShapeError, match=r"\[B, 3, 14\]"):
        g.features_from_joints(torch.zeros(2, 2, 14))


def test_encoder_depth_precision_and_batch_follow_their_arguments(panda_pair):
    g = SpatialTemporalGraph(panda_pair)
    assert len(RobotGraphEncoder(g, hidden=16, layers=2).gcn.convs) == 2
    torch.manual_seed(0)
    enc = RobotGraphEncoder(g, hidden=16, layers=2).double()
    q, _ = _features(g, batch=5)  # a batch size other than the history length
    h = enc(q.double())
    assert h.dtype == torch.float64 and h.shape == (5, g.num_nodes, 16)
    for b in (0, 4):
        torch.testing.assert_close(h[b : b + 1], enc(q[b : b + 1].double()))
    pos = torch.zeros(2, 3, 14, 3)
    assert g.node_features(pos.float()).dtype == torch.float32 and g.node_features(pos.double()).dtype == torch.float64
    with pytest.raises(ShapeError, match=r"joint positions must be \[B, 3, 14, 3\], got \(2, 3, 14, 2\)"):
        g.node_features(torch.zeros(2, 3, 14, 2))


def test_graph_arguments_edges_and_distance_features_exactly(panda_pair):
    assert SpatialTemporalGraph(panda_pair, history=1).num_nodes == 14  # the current step alone is allowed
    with pytest.raises(ValueError, match="history must be at least 1"):
        SpatialTemporalGraph(panda_pair, history=0)
    with pytest.raises(ValueError, match="temporal must be 'all_pairs' or 'consecutive', got 'ring'"):
        SpatialTemporalGraph(panda_pair, temporal="ring")
    g = SpatialTemporalGraph(panda_pair, history=3)
    m = g.nodes_per_step
    want = {(t * m + i, t * m + j) for t in range(3) for i, j in g.spatial_edges_per_step}
    assert set(g.spatial_edges) == want and all(isinstance(a, int) for e in g.spatial_edges for a in e)
    pos = torch.zeros(1, 3, m, 3, dtype=torch.float64)
    pos[0, :, 1, 0] = 0.5  # joint 1 half a metre from joint 0 (and every other joint) along x
    feats = g.node_features(pos)[0, :m]  # the oldest step's nodes: [xyz 3 | distances m | arm 2]
    assert feats[0, 3 + 1] == pytest.approx(0.5) and feats[1, 3 + 0] == pytest.approx(0.5)
    assert feats[0, 3 + 0] == 0.0 and feats[0, 3 + 2] == pytest.approx(0.0, abs=1e-8)
    assert g.batch_adjacency(2).shape != g.batch_adjacency(3).shape  # cached per batch size
    assert torch.equal(g.batch_edge_index(2)[:, g.edge_index.shape[1] :], g.edge_index + g.num_nodes)


def test_gcn_depth_bounds_and_relu_between_layers_only():
    assert len(GCNEncoder(5, hidden=8, layers=1).convs) == 1
    with pytest.raises(ValueError, match="at least 1 layer, got 0"):
        GCNEncoder(5, hidden=8, layers=0)
    torch.manual_seed(0)
    enc = GCNEncoder(5, hidden=8, layers=3, normalize=True)
    edges = torch.tensor([[0, 1, 1, 2], [1, 0, 2, 1]])
    x = torch.randn(1, 3, 5)
    h = x.reshape(3, 5)
    for i, conv in enumerate(enc.convs):
        h = conv(h, edges)
        h = torch.relu(h) if i < 2 else h
    out = enc(x, edges)
    torch.testing.assert_close(out, h.reshape(1, 3, 8))
    assert float(out.min()) < 0  # no ReLU after the last layer
