"""The vectors a controller step reads and writes, as block layouts: its gains, its state, its
inputs and its diagnostics (per law variant, ``ramgen/control/laws.py``).  The C API, the
Python runtime and the scenario files name the blocks by these names."""
from __future__ import annotations

from ramgen.model.layout import Block, Layout
from ramgen.model.loader import GeneratedModel
from ramgen.control.gains import Variant
from ramgen.control.gains import blocks as gain_blocks
from ramgen.control.laws import LawOptions, _split_tasks, levels, lower_filtered


def gains_layout(gm: GeneratedModel, opts: LawOptions) -> Layout:
    """The gains vector of a variant: the blocks of ``ramgen.control.gains.SPECS`` it has."""
    v = Variant(opts.scheme, opts.law, opts.resolution, levels(gm), lower_filtered(gm, opts))
    B = [Block(*b) for b in gain_blocks(v, gm.n, gm.m, _split_tasks(gm), len(gm.theta_d), len(gm.theta_k))]
    return Layout(f"{gm.name}_{opts.tag}_gains", B)


def state_layout(gm: GeneratedModel, opts: LawOptions) -> Layout:
    n, m = gm.n, gm.m
    pd, pk = len(gm.theta_d), len(gm.theta_k)
    pdk = len(gm.manifest["coupling"])
    nl = max(levels(gm) - 1, 1)
    B = [Block("theta_d", pd, 1, "estimate of theta_d"),
         Block("theta_k", pk, 1, "estimate of theta_k")]
    velocity = [Block("q_m", n, 1, "previous joint-angle input [rad] (the velocity estimator, f_v > 0)"),
                Block("v_q", n, 1, "joint velocity the step used [rad/s] (the velocity estimator's state)")]
    started = Block("started", 1, 1, "0 before the first step, then 1")
    if opts.scheme == "ch":
        return Layout(f"{gm.name}_{opts.tag}_state", B + velocity + [started])
    B += [Block("theta_dk", pdk, 1, "estimate of the coupling parameters theta_dk"),
          Block("D", n, 1, "estimated disturbance bounds D_i [N m]"),
          Block("P_d", pd, pd, "BGF gain for theta_d"),
          Block("P_k", pk, pk, "BGF gain for theta_k"),
          Block("y_d", n, 1, "filtered torque y_d"),
          Block("W1", n, pd, "filter state of Y_a"),
          Block("W2", n, pd, "filter state of Y_b"),
          Block("x_f", m, 1, "filter state of the measured tasks"),
          Block("W_k", m, pk, "filtered kinematic regressor W_k"),
          Block("tau_prev", n, 1, "previous commanded torque [N m]"),
          Block("shape", n, 1, "transition-shaping offset [N m]"),
          Block("regime", nl, 1, "per lower level: 1 while its largest lambda_G exceeds Delta, else 0"),
          started]
    if lower_filtered(gm, opts):
        B.append(Block("v_f", n, nl, "filtered joint-velocity contribution of each lower level "
                       "(column i-1: level i) [rad/s]"))
    if opts.law == "default":
        B.append(Block("s_f", n, 1, "filtered joint sliding vector driving the robust bound's "
                       "adaptation [rad/s] (default law)"))
    return Layout(f"{gm.name}_{opts.tag}_state", B + velocity)


def input_layout(gm: GeneratedModel) -> Layout:
    n, m = gm.n, gm.m
    return Layout(f"{gm.name}_inputs", [
        Block("t", 1, 1, "time [s]"),
        Block("q", n, 1, "joint angles [rad]"),
        Block("qd", n, 1, "joint velocities [rad/s] (with gains.f_v > 0: read at the first step only)"),
        Block("x", m, 1, "measured tasks (vision)"),
        Block("xd", m, 1, "desired tasks"),
        Block("xd_dot", m, 1, "desired task velocities"),
        Block("xd_ddot", m, 1, "desired task accelerations")])


def diag_layout(gm: GeneratedModel) -> Layout:
    n, m = gm.n, gm.m
    nl = max(levels(gm) - 1, 1)   # per lower level i = 2..k (level 1 with a single task)
    return Layout(f"{gm.name}_diagnostics", [
        Block("sigma", nl, 1, "per level: smallest singular value of the matrix the priority resolution "
              "inverts (J_i N_{i-1}; J_i for eq. 68; J1 with a single task)"),
        Block("damping", nl, 1, "per level: largest damping factor (lambda_G, or gamma for C-H)"),
        Block("mu", nl, 1, "per level: subtask activation mu"),
        Block("xtilde", m, 1, "task errors x_d - x"),
        Block("s_q", n, 1, "joint sliding vector qdr - qd"),
        Block("tau", n, 1, "unshaped control torque [N m]"),
        Block("qdr", n, 1, "reference joint velocity"),
        Block("gain", nl, 1, "per level: gain of the level's damped inverse |(J_i N_{i-1})*| "
              "(0 with one task)"),
        Block("lower_norm", nl, 1, "per level: norm of its joint-velocity contribution before "
              "saturation [rad/s]"),
        Block("saturated", 1, 1, "1 while the command is clipped to tau_limit (RAM), else 0")])
