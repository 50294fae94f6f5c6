"""MSOT-Q: multi-sensor SLAM, target detection, planning and control for quadruped robots."""

__version__ = "0.1.0"
