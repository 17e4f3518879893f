"""gcmpc: real-time multi-task MPPI with a learned goal-conditioned terminal value."""

__version__ = "0.2.0"
