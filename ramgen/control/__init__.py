"""The control layer: priority resolution, the RAM and C-H steps as CasADi graphs, the gain check."""
