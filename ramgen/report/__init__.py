"""Reports of a run: metrics and figures."""
