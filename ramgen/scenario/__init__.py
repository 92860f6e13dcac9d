"""Scenario files: parsing and validation of a run (robot, trajectory, gains, sensing)."""
