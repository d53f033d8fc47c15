"""The paper's SLAM strategies: pairwise ICP, metascan ICP, pairwise LUM, metascan LUM.

Every strategy starts each scan at the previous corrected pose moved by the odometry
increment, registers the scan with ICP (icp.py) against
- pairwise: the previous scan (the last graph node; with `map.local_nodes` > 1 the scans of the
  last few nodes, a sliding window, still without loop closing);
- metascan: the union of all registered scans before it. To keep the cost per scan
  flat, the union lives in a voxel hash map (`VoxelMap`: tiles of `tile` metres, at
  most `max_per_voxel` points per `map_voxel` cell, as KISS-ICP keeps its map) and ICP
  searches only the tiles that can hold a closest point of the current scan (its
  bounding box grown by the distance limit and a margin). `exact_metascan=True` keeps
  every point and one k-d tree over all of them (the paper's literal metascan, for tests).
LUM strategies add an edge for every pair of poses closer than `loop_dist` (3D
distance as in the paper, or 2D with `loop_2d`) and relax all scans so far (lum.py)
each time a loop is detected (a new edge to a scan at least `loop_min_gap` scans back),
or once at the end with `relax="end"`.

Every scan's pose history (ICP, then every relaxation that moved it) and per-scan
timings are recorded, like 3DTK's .frames files.

The package: `config` (SlamConfig, nested sections), `engine` (SlamEngine: the state and
the steps of one run; run_strategy), `matching` (ICP of one scan and its second starts),
`nodes` (a node's scan as a model), `loops` (loop edges, the LUM call), `deskew`, `result`.
"""

from ..strategy_names import STRATEGIES
from ..voxel_map import VoxelMap
from .config import SlamConfig
from .deskew import turn_rates
from .engine import SlamEngine, run_strategy
from .loops import detect_loop_edges
from .matching import motion_sigma as _motion_sigma
from .nodes import lum_points
from .nodes import normals as _normals
from .result import FRAME_ICP, FRAME_LUM, SlamResult


def _lum_method(cfg: SlamConfig) -> str:
    """LUM's edge model for cfg (benches call it by this name)."""
    return cfg.lum_edge_method


__all__ = ["FRAME_ICP", "FRAME_LUM", "STRATEGIES", "SlamConfig", "SlamEngine", "SlamResult", "VoxelMap",
           "_lum_method", "_motion_sigma", "_normals", "detect_loop_edges", "lum_points", "run_strategy",
           "turn_rates"]
