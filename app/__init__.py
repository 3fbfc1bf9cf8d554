"""FastAPI + viser dashboard server for tract (no model math lives here)."""
