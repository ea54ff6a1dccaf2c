"""A constant-velocity Kalman filter for one coordinate, the tracker's smoother and predictor."""

from __future__ import annotations

import math

__all__ = ["CV1D", "q_for_bandwidth"]

#: Initial velocity variance, relative to the first measurement's variance: the velocity of a
#: fresh track is unknown (plus 1 in absolute units, so a zero variance stays unknown too).
_UNKNOWN_VELOCITY = 1e6


class CV1D:
    """A constant-velocity Kalman filter for one coordinate (white-acceleration model)."""

    __slots__ = ("q", "r", "x", "v", "p11", "p12", "p22", "n")

    def __init__(self, q: float, r: float) -> None:
        self.q = q  # acceleration PSD (unit²/s³)
        self.r = r  # measurement variance (unit²)
        self.n = 0
        self.x = self.v = 0.0
        self.p11 = self.p12 = self.p22 = 0.0

    def reset(self, x0: float, r0: float) -> None:
        self.x, self.v, self.n = x0, 0.0, 1
        self.p11, self.p12 = r0, 0.0
        self.p22 = _UNKNOWN_VELOCITY * r0 + 1.0

    def predict(self, dt: float) -> None:
        if dt <= 0:
            return
        q = self.q
        self.x += self.v * dt
        p11 = self.p11 + 2 * dt * self.p12 + dt * dt * self.p22 + q * dt**3 / 3
        p12 = self.p12 + dt * self.p22 + q * dt * dt / 2
        self.p22 += q * dt
        self.p11, self.p12 = p11, p12

    def update(self, z: float, r: float) -> None:
        s = self.p11 + r
        k1, k2 = self.p11 / s, self.p12 / s
        e = z - self.x
        self.x += k1 * e
        self.v += k2 * e
        p11, p12, p22 = self.p11, self.p12, self.p22
        self.p11 = (1 - k1) * p11
        self.p12 = (1 - k1) * p12
        self.p22 = p22 - k2 * p12
        self.n += 1


def q_for_bandwidth(bandwidth_hz: float, r: float, dt: float) -> float:
    """Acceleration PSD giving a steady-state CV Kalman filter of natural frequency ≈ bandwidth.

    For the continuous-time white-acceleration model with measurement PSD ``r·dt`` the
    steady-state filter is second order with ``ω_n = (q / (r dt))^(1/4)`` and damping 1/√2.
    """
    w = 2.0 * math.pi * bandwidth_hz
    return w**4 * r * dt
