"""The sensors' noise model: what the simulator draws, and the factor sigmas SLAM uses for it.

The paper's errors (gyro 0.5 deg, accelerometer 0.05 m, sonar 0.002 m and 0.5 deg) are, in the
authors' own simulator, *95 % maximum errors*: each is a bound b, the draw is Gaussian with
sigma = b / 1.96, and the draw is clipped at the bound. `NoiseModel.per_bound` is that 1.96 (1.0
gives the `harsh` variant in which the bound is used as sigma). We clip at +-b, both sides, so the
noise stays zero-mean (the authors clip the upper side only).

Odometry, per step of commanded length d after a heading change dtheta:
  - gyro: dtheta' = dtheta + w_g, w_g ~ N(0, sigma_g) clipped;
  - accelerometer: bound b_a = min(accel_bound, accel_fraction * d); one draw w_a ~ N(0, b_a/1.96)
    clipped, applied along the noisy heading (dx += w_a cos dtheta', dy += w_a sin dtheta'), so
    there is no lateral error and none at all on a turn in place; or, with `isotropic`, added to
    the body-frame x and y independently (the pre-fidelity simulator, kept for the `harsh` variant).

A consistent estimator models the noise the world has: every factor sigma is the standard
deviation of the clipped draw (`clipped_std`), and a translation axis that gets no noise (the
lateral axis, both axes on a turn in place) gets the small `floor_xy` instead of zero, so the
factor's information stays finite.

This module sits below both the simulator (`pipeline.sim`) and the estimator (`pipeline.mapping`).
"""

import math
from dataclasses import dataclass

import numpy as np

from pipeline.geometry import clip


def clipped_std(c: float) -> float:
    """Standard deviation of Z ~ N(0, 1) clipped at +-c (values beyond become +-c)."""
    if not math.isfinite(c):
        return 1.0
    inside = math.erf(c / math.sqrt(2.0))               # P(|Z| <= c)
    pdf = math.exp(-0.5 * c * c) / math.sqrt(2.0 * math.pi)
    return math.sqrt(inside - 2.0 * c * pdf + c * c * (1.0 - inside))


@dataclass(frozen=True)
class NoiseModel:
    per_bound: float        # standard deviations per bound: sigma = bound / per_bound
    clip: bool              # clip each draw at +-bound
    isotropic: bool         # translation noise on body x and y (else along the noisy heading)
    floor_xy: float         # m, factor sigma of a translation axis that gets no noise
    accel_bound: float      # m per step
    accel_fraction: float   # the accelerometer bound is at most this fraction of the step length
    gyro_bound: float       # rad per step
    range_bound: float      # m, sonar
    bearing_bound: float    # rad, sonar
    rdv_xy_bound: float     # m, relative position of an observed teammate (each axis)
    rdv_theta_bound: float  # rad, its relative heading

    # -- one channel ---------------------------------------------------------------------------
    def sigma(self, bound: float) -> float:
        """Sigma of the Gaussian drawn for an error of 95 % bound `bound`."""
        return bound / self.per_bound

    def std(self, bound: float) -> float:
        """Standard deviation of what is drawn (the clipped Gaussian): the factor sigma."""
        return self.sigma(bound) * (clipped_std(self.per_bound) if self.clip else 1.0)

    def draw(self, bound, z):
        """Noise of bound `bound` from standard normal variates `z`."""
        v = np.asarray(z, float) * (np.asarray(bound, float) / self.per_bound)
        return clip(v, -np.asarray(bound), bound) if self.clip else v

    def draw1(self, bound: float, z: float) -> float:
        """`draw` for one variate, in scalar arithmetic (the same value)."""
        b = float(bound)
        v = float(z) * (b / self.per_bound)
        return min(max(v, -b), b) if self.clip else v

    def accel(self, distance: float) -> float:
        """The accelerometer's bound for a step of `distance` m."""
        return min(self.accel_bound, self.accel_fraction * abs(distance))

    # -- factor sigmas -------------------------------------------------------------------------
    def odometry_sigmas(self, distance: float) -> np.ndarray:
        """(x, y, theta) sigmas of the odometry factor of a step of commanded `distance` m, in
        the measurement's frame (x along the heading reached)."""
        a = max(self.std(self.accel(distance)), self.floor_xy)
        lateral = a if self.isotropic else self.floor_xy
        return np.array([a, lateral, self.std(self.gyro_bound)])

    def bearing_range_sigmas(self) -> np.ndarray:
        return np.array([self.std(self.bearing_bound), self.std(self.range_bound)])

    def rendezvous_sigmas(self) -> np.ndarray:
        xy = self.std(self.rdv_xy_bound)
        return np.array([xy, xy, self.std(self.rdv_theta_bound)])
