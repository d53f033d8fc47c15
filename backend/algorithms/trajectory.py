"""The one trajectory type every reader, strategy and metric speaks."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import geometry


@dataclass
class Trajectory:
    """N timed 6D poses (x, y, z, roll, pitch, yaw; see geometry.py for the convention).

    `indices` are the 0-based scan indices the poses belong to, when known (a SLAM
    result over a dataset); None for a free-running stream such as a TUM file.
    """

    timestamps: np.ndarray  # (N,) float64 seconds
    poses: np.ndarray  # (N, 6) float64
    indices: np.ndarray | None = None  # (N,) int64
    name: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.timestamps = np.asarray(self.timestamps, dtype=np.float64).reshape(-1)
        self.poses = np.asarray(self.poses, dtype=np.float64).reshape(-1, 6)
        if self.indices is not None:
            self.indices = np.asarray(self.indices, dtype=np.int64).reshape(-1)
            if len(self.indices) != len(self.poses):
                raise ValueError(f"trajectory {self.name!r}: {len(self.indices)} indices for {len(self.poses)} poses")
        if len(self.timestamps) != len(self.poses):
            raise ValueError(f"trajectory {self.name!r}: {len(self.timestamps)} timestamps for {len(self.poses)} poses")

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def xyz(self) -> np.ndarray:
        return self.poses[:, :3]

    @property
    def yaw(self) -> np.ndarray:
        return self.poses[:, 5]

    def matrices(self) -> np.ndarray:
        return geometry.pose_to_matrix(self.poses)

    @classmethod
    def from_matrices(cls, timestamps, T, **kw) -> Trajectory:
        return cls(timestamps, geometry.matrix_to_pose(T), **kw)

    def subset(self, sel) -> Trajectory:
        return Trajectory(self.timestamps[sel], self.poses[sel],
                          None if self.indices is None else self.indices[sel], self.name, dict(self.meta))

    def at_times(self, t) -> np.ndarray:
        """Poses interpolated at times t (clamped at the ends)."""
        return geometry.interpolate_poses(t, self.timestamps, self.poses)
