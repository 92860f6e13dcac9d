"""Sensing realism: camera noise, latency and rate, encoder quantization, velocity filter.

The ``[sensing]`` scenario section (every field optional; the defaults are perfect
sensing, the exact arithmetic of a scenario without the section):

``vision_noise``     standard deviation of Gaussian noise added to each camera image, per
                     task row in the task's units (a number for all rows, or one per row)
``vision_latency``   whole control periods between a camera image and its use
``vision_every``     camera rate: one image every k-th control period (the same field as
                     ``plant.vision_every``, which keeps working; give one of the two)
``encoder_counts``   encoder counts per revolution (one number or one per joint); the
                     controller sees q quantized to 2 pi / counts (round to nearest)
``velocity_cutoff_hz`` when given, the controller's joint velocity is the backward
                     difference of the measured positions through a first-order low-pass,
                     exactly discretized: v_k = a v_{k-1} + (1 - a)(q_m,k - q_m,k-1) / h,
                     a = exp(-2 pi f_c h); without it the controller sees the true velocity
``velocity_filter``  where that filter runs: ``sensor`` (default: the sensing model, the
                     controller's qd input is the filtered velocity) or ``step`` (the
                     controller step's own estimator, gain f_v = velocity_cutoff_hz: the
                     same filter of the q inputs, state in the step's state; the qd input
                     is read at the first step only, and the sensing passes the true one);
                     ``step`` without ``velocity_cutoff_hz``: the gain designer chooses the
                     cutoff for the robot, its gains and the rate (``designed_cutoff``)
``seed``             seed of the noise sequence (default 0)

Per period k the camera image is c_k = x(q_k) + n_k when k is a camera period, else
c_{k-1} (the last image held); the controller uses c_{k-L} (L = latency).  Before t = 0
the arm is taken to rest at its initial state: images of negative periods are c_0, the
velocity filter starts at qd(0) with the previous reading q_m(0) - h qd(0), so v_0 = qd(0)
up to round-off.  The noise n_k (one draw per period and task row, used on camera
periods) depends only on the seed, so it is the same for every camera rate, latency and
scheme; both backends take it as a precomputed input sequence.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ramgen.scenario.schema import fields

MAX_LATENCY = 64   # periods; the C driver's delay line is a fixed-size array of this length

FIELDS = fields("sensing")   # ramgen.scenario.schema: the section's fields


@dataclass(frozen=True)
class Sensing:
    vision_noise: tuple = ()           # per task row std; () = none
    vision_latency: int = 0
    encoder_counts: tuple = ()         # per joint counts per revolution; () = ideal
    velocity_cutoff_hz: float | None = None
    seed: int = 0
    velocity_in_step: bool = False     # velocity_filter = "step": the controller filters
    designed_cutoff: bool = False      # velocity_filter = "step" without a cutoff: the designer's

    @property
    def noisy(self) -> bool:
        return any(s > 0 for s in self.vision_noise)

    @property
    def quantized(self) -> bool:
        return len(self.encoder_counts) > 0

    @property
    def filtered(self) -> bool:
        """The sensing model filters the velocity (velocity_filter = "sensor")."""
        return self.velocity_cutoff_hz is not None and not self.velocity_in_step

    @property
    def step_cutoff_hz(self) -> float:
        """The step's velocity-estimator gain f_v: the cutoff where the step filters, else 0."""
        return float(self.velocity_cutoff_hz) if self.velocity_in_step and self.velocity_cutoff_hz else 0.0

    @property
    def ideal(self) -> bool:
        return not (self.noisy or self.quantized or self.filtered or self.vision_latency)

    @property
    def tail(self) -> int:
        """Images held in the loop state: the delay line (at least the one held image)."""
        return max(1, self.vision_latency)

    def resolution(self) -> np.ndarray:
        return np.array([2 * math.pi / c for c in self.encoder_counts])

    def filter_coefficient(self, h: float) -> float:
        return math.exp(-2 * math.pi * self.velocity_cutoff_hz * h)

    def state_size(self, n: int, m: int) -> int:
        """Loop-state entries after [q, qd, controller state]: delay line, encoder filter."""
        return self.tail * m + (2 * n if self.filtered else 0)

    def noise(self, K: int, m: int) -> np.ndarray:
        """(K, m) noise sequence n_k of the camera (zeros without noise)."""
        if not self.noisy:
            return np.zeros((K, m))
        rng = np.random.default_rng(np.random.SeedSequence(self.seed))
        return rng.standard_normal((K, m)) * np.asarray(self.vision_noise)

    def quantize(self, q: np.ndarray) -> np.ndarray:
        if not self.quantized:
            return np.asarray(q, dtype=float)
        res = self.resolution()
        return res * np.floor(np.asarray(q, dtype=float) / res + 0.5)

    def initial(self, x0: np.ndarray, noise0: np.ndarray, q0: np.ndarray, qd0: np.ndarray, h: float) -> np.ndarray:
        """Initial sensing state: the delay line full of the first image (zeros when
        ideal: the first period always takes an image, as without this section), then
        the encoder filter's previous reading and velocity."""
        if self.vision_latency:
            img = np.asarray(x0, dtype=float) + (noise0 if self.noisy else 0.0)
            parts = [np.tile(img, self.tail)]
        else:
            parts = [np.zeros(len(x0))]
        if self.filtered:
            parts += [self.quantize(q0) - h * np.asarray(qd0, dtype=float), np.asarray(qd0, dtype=float)]
        return np.concatenate(parts)


def _int(src, path, v, lo):
    from ramgen.scenario.fields import ScenarioError
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ScenarioError(src, path, f"must be an integer >= {lo}, got {v!r}")
    return v


def parse_sensing(src: str, table: dict, n: int, m: int) -> tuple[Sensing, int | None]:
    """The [sensing] table -> (Sensing, vision_every or None when not given here)."""
    from ramgen.scenario.fields import ScenarioError, known_keys, number
    known_keys(src, "sensing", table, FIELDS)

    def per(key, size, what):
        v = table[key]
        if isinstance(v, list):
            if len(v) != size:
                raise ScenarioError(src, f"sensing.{key}", f"must have {size} entries ({what}), got {len(v)}")
            return v
        return [v] * size

    noise = ()
    if "vision_noise" in table:
        noise = tuple(number(src, f"sensing.vision_noise", x, nonneg=True) for x in per("vision_noise", m, "task rows"))
    lat = _int(src, "sensing.vision_latency", table.get("vision_latency", 0), 0)
    if lat > MAX_LATENCY:
        raise ScenarioError(src, "sensing.vision_latency", f"must be <= {MAX_LATENCY} periods, got {lat}")
    every = _int(src, "sensing.vision_every", table["vision_every"], 1) if "vision_every" in table else None
    counts = ()
    if "encoder_counts" in table:
        counts = tuple(_int(src, "sensing.encoder_counts", c, 1) for c in per("encoder_counts", n, "joints"))
    fc = None
    if "velocity_cutoff_hz" in table:
        fc = number(src, "sensing.velocity_cutoff_hz", table["velocity_cutoff_hz"], positive=True)
    seed = _int(src, "sensing.seed", table.get("seed", 0), 0)
    where = table.get("velocity_filter", "sensor")
    if where not in ("sensor", "step"):
        raise ScenarioError(src, "sensing.velocity_filter", f"must be \"sensor\" or \"step\", got {where!r}")
    return Sensing(noise, lat, counts, fc, seed, velocity_in_step=where == "step",
                   designed_cutoff=where == "step" and fc is None), every
