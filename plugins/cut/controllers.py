"""Stiffness controllers of the data collection (sec. 3.8): fixed-parameter, tuned, and randomised per stroke.

On the sawing (X) and vertical (Z) axes F = K (x* - x) - D v with D = 2 zeta sqrt(K M) (zeta = 0.7, M the
arm's apparent mass); Y is held at 0 by a stiffer spring. The desired trajectory saws sinusoidally over a
fixed range (x* = A sin 2 pi phi, A = 2 cm: a 4 cm sawing range) while z* descends at a constant rate from
the start height to 1 cm below the board. The randomised setting draws new stiffnesses, rate and
frequency at each stroke (half a sawing period); the phase is integrated so x* stays continuous.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

SAW_AMPLITUDE_M = 0.02
#: SCHED_FIFO priority of the 1 kHz control thread on the real clock (1-99; 0: the OS's normal scheduling),
#: as a robot's real-time control thread runs (dlrobo_cut.mpc.realtime_scheduling)
RT_PRIORITY = 50
MASS_KG = 2.0
ZETA = 0.7
KY_N_M = 800.0
Z_FLOOR_M = -0.01


@dataclass(frozen=True)
class StiffnessParams:
    kx: float = 500.0  # N/m
    kz: float = 400.0  # N/m
    rate_m_s: float = 0.02  # downward speed of z*
    freq_hz: float = 1.0  # sawing frequency

    def to_dict(self) -> dict:
        return asdict(self)


FIXED = StiffnessParams()
RANDOM_RANGES = {"kx": (200.0, 1200.0), "kz": (200.0, 1200.0), "rate_m_s": (0.005, 0.08), "freq_hz": (0.3, 2.5)}
TUNING_GRID = [
    StiffnessParams(kx, kz, rate, freq)
    for kx in (800.0,)
    for kz in (500.0, 1000.0)
    for rate in (0.03, 0.06)
    for freq in (0.7, 1.5, 2.5)
]


def spring(kx: float, kz: float, x_target: float, z_target: float, position: np.ndarray, velocity: np.ndarray):
    """(F_x, F_y, F_z): springs of stiffness kx, kz towards the targets, damped at ZETA, Y held at 0."""
    return np.array(
        [
            kx * (x_target - position[0]) - 2 * ZETA * math.sqrt(kx * MASS_KG) * velocity[0],
            y_hold(position[1], velocity[1]),
            kz * (z_target - position[2]) - 2 * ZETA * math.sqrt(kz * MASS_KG) * velocity[2],
        ]
    )


def y_hold(y: float, vy: float) -> float:
    """The spring that holds the knife's Y (normal to the blade) at 0, N."""
    return -KY_N_M * y - 2 * ZETA * math.sqrt(KY_N_M * MASS_KG) * vy


def random_params(rng: np.random.Generator) -> StiffnessParams:
    return StiffnessParams(**{k: float(rng.uniform(*r)) for k, r in RANDOM_RANGES.items()})


class StiffnessController:
    """Force command (F_x, F_y, F_z) from the knife's position and velocity, one call per control period."""

    def __init__(
        self, params: StiffnessParams, z_start: float, period_s: float, rng: np.random.Generator | None = None
    ):
        self.params, self.period, self.rng = params, period_s, rng
        self.phase = 0.0
        self.z_target = z_start
        self.strokes = 0

    def __call__(self, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        p = self.params
        x_target = SAW_AMPLITUDE_M * math.sin(2.0 * math.pi * self.phase)
        force = spring(p.kx, p.kz, x_target, self.z_target, position, velocity)
        stroke = int(2.0 * self.phase)
        self.phase += p.freq_hz * self.period
        self.z_target = max(Z_FLOOR_M, self.z_target - p.rate_m_s * self.period)
        if self.rng is not None and int(2.0 * self.phase) != stroke:
            self.params = random_params(self.rng)
            self.strokes += 1
        return force


RETREAT_HOLD_S = 0.2  # the knife held where it was before it is lifted
RETREAT_SPEED_M_S = 0.05
RETREAT_CLEARANCE_M = 0.01  # above the cut's start height, which is clear of the item


class Retreat:
    """The fallback when DeepMPC's optimiser is lost mid-cut: the fixed-parameter stiffness holds the knife
    where it was, then its target rises straight up to `clear_z`; `clear` once the knife is there."""

    def __init__(self, position: np.ndarray, clear_z: float, period_s: float) -> None:
        self.x, self.z_target, self.clear_z, self.period = float(position[0]), float(position[2]), clear_z, period_s
        self.t, self.clear = 0.0, False

    def __call__(self, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        self.t += self.period
        if self.t > RETREAT_HOLD_S:
            self.z_target = min(self.clear_z, self.z_target + RETREAT_SPEED_M_S * self.period)
        self.clear = self.z_target >= self.clear_z and position[2] >= self.clear_z - 2e-3
        return spring(FIXED.kx, FIXED.kz, self.x, self.z_target, position, velocity)
