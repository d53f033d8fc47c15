"""File names of the scan folders refpath reads: 3DTK/uos and the paper's rts recordings.

One home for them, so that the readers, the importer and `refpath info` agree on what a
scan folder holds.
"""

from __future__ import annotations

import re

UOS_SCAN = re.compile(r"^scan(\d+)\.3d$", re.IGNORECASE)  # scanNNN.3d; NNN: the file number
RTS_SCAN = re.compile(r"^scan3d_(\d+)_(\d+)\.3d$", re.IGNORECASE)  # scan3d_0_N.3d; N: its odometry line
RTS_ODOMETRY_NAME = "odometry_0_sync_interpol.dat"  # one line per scan, line N belongs to scan3d_0_N
