"""A graph node's scan as a model: its points, k-d tree, normals, likelihood grid and LUM points."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from .. import correlative
from ..icp import build_tree, densify_line, estimate_normals, voxel_reduce

if TYPE_CHECKING:
    from .config import SlamConfig


@dataclass
class NodeModel:
    """One node's scan as a model, in the scan's own frame; None where the strategy needs none."""
    points: np.ndarray
    tree: cKDTree | None  # pairwise target and LUM (metascan ICP searches the map instead)
    normals: np.ndarray | None  # ICP's (point-to-plane; None when the map estimates them lazily)
    lum_normals: np.ndarray | None  # LUM's plane edges' (the same array unless gated apart)
    grid: correlative.LikelihoodGrid | None  # correlative start (pairwise against the last node)
    lum_points: np.ndarray | None  # LUM's data points


def node_model(scan: np.ndarray, cfg: SlamConfig, *, with_tree: bool, with_normals: bool, lum_gate: float,
               with_grid: bool, for_lum: bool) -> NodeModel:
    """scan (raw, robot frame) as a model. lum_gate: the planarity gate of lum_normals."""
    s = cfg.scan
    # densify from the raw scan: before any reduction reorders it, it is in beam order
    mp = (densify_line(scan, s.model_densify, s.model_densify_gap) if s.model_densify > 0
          else voxel_reduce(scan, s.model_voxel))
    tree = build_tree(mp) if with_tree else None
    nrm = lnrm = None
    if with_normals:
        nrm, lnrm = estimate_normals(mp, k=cfg.icp.normal_k, planarity=(cfg.icp.normal_planarity, lum_gate))
    grid = correlative.LikelihoodGrid(mp, cfg.csm.csm_res, cfg.csm.csm_sigma) if with_grid else None
    return NodeModel(mp, tree, nrm, lnrm, grid, lum_points(scan, cfg) if for_lum else None)


def lum_points(scan: np.ndarray, cfg: SlamConfig) -> np.ndarray:
    """A scan's LUM data points: reduced by lum_voxel, at most lum_max_points evenly spread."""
    lp = voxel_reduce(scan, cfg.lum.lum_voxel)
    if len(lp) > cfg.lum.lum_max_points:
        lp = lp[np.linspace(0, len(lp) - 1, cfg.lum.lum_max_points).astype(int)]
    return lp


def normals(pts: np.ndarray, cfg: SlamConfig, at: np.ndarray | None = None) -> np.ndarray:
    """ICP's model normals of pts (at the points `at` only, if given)."""
    return estimate_normals(pts, k=cfg.icp.normal_k, at=at, planarity=cfg.icp.normal_planarity)
