"""magnet-bench: a reproducibility benchmark for multi-agent RL on Pommerman."""

__version__ = "0.1.0"
