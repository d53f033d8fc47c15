"""The 3D view (viser) behind a session-gated proxy."""
