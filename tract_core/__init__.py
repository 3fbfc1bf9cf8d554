"""tract: TRACT (Temporally Routed Action Chunks with Chronological Phase Authority) in simulation."""

__version__ = "0.1.0"
