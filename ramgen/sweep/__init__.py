"""Monte Carlo sweeps of a scenario on Dask."""
