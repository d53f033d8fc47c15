"""refpath: trustworthy reference paths for urban SLAM and scores against them."""

__version__ = "0.1.0"
