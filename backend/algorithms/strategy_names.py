"""The names of the SLAM strategies and of the baselines: one definition, in a module that
imports nothing, so the CLI's options and the job kinds' parameters can list them without
loading the SLAM code (scipy, ~2 s on the shared machine)."""

STRATEGIES = ("pairwise-icp", "metascan-icp", "pairwise-lum", "metascan-lum")
BASELINES = ("odometry", "odometry-gyro", "gps")
