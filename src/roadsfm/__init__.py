"""roadsfm: road-aware monocular structure from motion and road homography estimation."""

__version__ = "0.1.0"
