"""Per-point classes (the paper's Fig. 5 colours ground / wall / other).

They live here, not in `dataset.py`, because the classifier and the map matchers in
`algorithms/` use them and the pure core imports nothing above it; `dataset` re-exports them.
"""

CLASS_UNKNOWN, CLASS_GROUND, CLASS_WALL, CLASS_OTHER = 0, 1, 2, 3
CLASS_NAMES = {CLASS_UNKNOWN: "unknown", CLASS_GROUND: "ground", CLASS_WALL: "wall", CLASS_OTHER: "other"}
