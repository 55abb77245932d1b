"""The robot's ball tracker: noisy detections of the ball in flight and the Kalman filter that estimates its state.

A camera tracker detects the ball with an error that shrinks as the flight goes on (white Gaussian noise whose std
decays with the time since the release, ``estimate_std``), and reports a filtered estimate of position and
velocity: what the paper's robot observes ("the estimated ball position and velocity"). ``tracker: filtered``
(default) makes the observation that estimate, so a policy sees what the expert knows; ``tracker: raw`` makes it
the detections themselves, which a policy with a short observation window cannot filter.
"""

from __future__ import annotations

import math

import numpy as np

from fodmp_catch.config import CatchConfig
from fodmp_catch.throws import GRAVITY, flight

__all__ = ["BallFilter", "BallTracker", "estimate_std"]

#: a detection this surprising (squared Mahalanobis distance; chi-squared with 6 dof exceeds 40 with probability
#: below 1e-6) is not ballistic flight any more: the tracker re-acquires the ball from it
REACQUIRE_SURPRISE = 40.0


def estimate_std(config: CatchConfig, tau: float) -> tuple[float, float]:
    """Std of the tracker's position (m) and velocity (m/s) detections ``tau`` seconds after release."""
    decay = math.exp(-max(tau, 0.0) / config.noise_decay)
    pos = config.noise_pos_end + (config.noise_pos_start - config.noise_pos_end) * decay
    vel = config.noise_vel_end + (config.noise_vel_start - config.noise_vel_end) * decay
    return pos, vel


class BallFilter:
    """Kalman filter on ``[p, v]`` (6-D) of the ball in flight, from noisy ``(p, v)`` estimates."""

    def __init__(self, config: CatchConfig) -> None:
        self.config = config
        self.x = np.zeros(6)
        self.P = np.eye(6)
        self.started = False

    def noise(self, tau: float) -> np.ndarray:
        std_pos, std_vel = estimate_std(self.config, tau)
        return np.diag([max(std_pos, 1e-4) ** 2] * 3 + [max(std_vel, 1e-3) ** 2] * 3)

    def start(self, estimate: np.ndarray, held: np.ndarray, tau: float, tau_std: float = 0.0) -> None:
        """First estimate in flight, ``tau`` (expected, with ``tau_std``) seconds after the release from ``held``."""
        self.x = np.asarray(estimate, dtype=np.float64).copy()
        self.P = self.noise(tau)
        # pseudo-measurement: the release position, p - v tau + g tau^2 / 2 = held
        H = np.hstack([np.eye(3), -tau * np.eye(3)])
        velocity = self.x[3:]
        R = tau_std**2 * np.outer(velocity, velocity) + 1e-8 * np.eye(3)
        self._update(np.asarray(held, dtype=np.float64) - 0.5 * GRAVITY * tau * tau, H, R)
        self.started = True

    def predict(self, dt: float) -> None:
        drag = self.config.air_drag
        p, v = self.x[:3], self.x[3:]
        F = np.eye(6)
        if drag == 0.0:
            self.x = np.concatenate([p + v * dt + 0.5 * GRAVITY * dt * dt, v + GRAVITY * dt])
            F[:3, 3:] = dt * np.eye(3)
        else:
            speed = max(float(np.linalg.norm(v)), 1e-9)
            J = -drag * (speed * np.eye(3) + np.outer(v, v) / speed)  # d accel / d v
            F[:3, 3:] = dt * np.eye(3) + 0.5 * dt * dt * J
            F[3:, 3:] = np.eye(3) + dt * J
            p_new, v_new = flight(p, v, dt, drag, step=dt / 2)
            self.x = np.concatenate([p_new, v_new])
        Q = np.diag([1e-8] * 3 + [1e-6] * 3)  # the model is exact but for drag's linearisation
        self.P = F @ self.P @ F.T + Q

    def surprise(self, estimate: np.ndarray, tau: float) -> float:
        """The squared Mahalanobis distance of a detection from the prediction (chi-squared with 6 dof if the model
        holds)."""
        innovation = np.asarray(estimate, dtype=np.float64) - self.x
        return float(innovation @ np.linalg.solve(self.P + self.noise(tau), innovation))

    def update(self, estimate: np.ndarray, tau: float) -> None:
        self._update(np.asarray(estimate, dtype=np.float64), np.eye(6), self.noise(tau))

    def _update(self, z: np.ndarray, H: np.ndarray, R: np.ndarray) -> None:
        S = H @ self.P @ H.T + R
        K = np.linalg.solve(S, H @ self.P).T
        self.x = self.x + K @ (z - H @ self.x)
        self.P = (np.eye(6) - K @ H) @ self.P


class BallTracker:
    """Detections of the ball and, with ``tracker: filtered``, their Kalman-filtered estimate, once per control
    step: ``observe`` returns the ``(position, velocity)`` the observation carries."""

    def __init__(self, config: CatchConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.filter = BallFilter(config)
        self.held = np.zeros(3)
        self.last_tau = 0.0

    def observe(self, released: bool, ball_pos: np.ndarray, ball_vel: np.ndarray, tau: float) -> np.ndarray:
        if not released:  # held: seen exactly, at rest
            self.held = np.asarray(ball_pos, dtype=np.float64).copy()
            return np.concatenate([self.held, np.zeros(3)])
        std_pos, std_vel = estimate_std(self.config, tau)
        noise = self.rng.standard_normal(6)
        detection = np.concatenate([ball_pos + std_pos * noise[:3], ball_vel + std_vel * noise[3:]])
        if self.config.tracker == "raw":
            return detection
        if not self.filter.started:
            self.filter.start(detection, self.held, tau)  # the env knows when it released the ball
        else:
            self.filter.predict(tau - self.last_tau)
            if self.filter.surprise(detection, tau) > REACQUIRE_SURPRISE:
                # The ball hit something (the net, its rim): ballistic flight no longer explains the detections,
                # so the tracker re-acquires the ball from the detection, as a real tracker would after an impact.
                self.filter.x, self.filter.P = detection.copy(), self.filter.noise(tau)
            else:
                self.filter.update(detection, tau)
        self.last_tau = tau
        return self.filter.x.copy()
