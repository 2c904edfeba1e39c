"""trajbench: vehicle trajectory prediction toolkit and benchmark harness (Traj-LLM)."""

__version__ = "0.1.0"
