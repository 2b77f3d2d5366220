"""The spatial-temporal robot graph (paper Sec. 3.2) and its GCN encoder."""

from kstar.graph.encoder import GCNEncoder, RobotGraphEncoder
from kstar.graph.spatial_temporal import SpatialTemporalGraph

__all__ = ["GCNEncoder", "RobotGraphEncoder", "SpatialTemporalGraph"]
