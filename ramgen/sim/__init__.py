"""Simulation: plants (built-in RK4, generated C, MuJoCo) and the closed-loop drivers."""
