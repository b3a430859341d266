"""A quadrotor with a cascaded PID autopilot, flown on motion-capture data (section 4.3).

Rigid-body 6-DOF dynamics: thrust ``T`` along body z, body torques ``tau``, linear drag;
``m dv/dt = R e3 T - m g e3 - k_d v`` and ``I dw/dt = tau - w x I w``, integrated with
semi-implicit Euler at ``dt``. The autopilot is the cascade of section 4.3: a position
PID (on the motion-capture position, with noise) gives a desired acceleration, hence the
thrust and the desired roll and pitch for the current heading; a heading PID gives the
desired yaw; an attitude PD loop gives the torques. Motion capture (VICON) reports the
position and heading with Gaussian noise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._validate import as_rng, non_negative, positive
from .sensors import Pose, rotation_rpy

__all__ = ["QuadrotorParams", "AutopilotGains", "Quadrotor", "G"]

G = 9.80665


@dataclass(frozen=True)
class QuadrotorParams:
    """A small quadrotor (about the thesis's size)."""

    mass_kg: float = 1.2
    inertia_kgm2: tuple[float, float, float] = (0.012, 0.012, 0.022)
    drag_ns_per_m: float = 0.25
    max_thrust_n: float = 25.0
    max_tilt_rad: float = float(np.deg2rad(25.0))
    mocap_sigma_m: float = 0.001
    mocap_heading_sigma_rad: float = float(np.deg2rad(0.3))
    dt_s: float = 0.005

    def __post_init__(self):
        positive("mass_kg", self.mass_kg)
        positive("max_thrust_n", self.max_thrust_n)
        non_negative("mocap_sigma_m", self.mocap_sigma_m)
        positive("dt_s", self.dt_s)


@dataclass(frozen=True)
class AutopilotGains:
    """Cascaded PID gains (position: 1/s^2, 1/s, 1/s^3; attitude: 1/s^2, 1/s)."""

    kp_xy: float = 4.0
    kd_xy: float = 3.2
    ki_xy: float = 0.8
    kp_z: float = 6.0
    kd_z: float = 4.5
    ki_z: float = 1.5
    kp_att: float = 120.0
    kd_att: float = 22.0
    kp_yaw: float = 4.0
    kd_yaw: float = 1.5
    max_speed_m_s: float = 0.8


class Quadrotor:
    """State, dynamics, motion capture and autopilot of one vehicle.

    ``step(setpoint_m, yaw_setpoint_rad)`` advances one ``dt``; ``ground_z`` (a callable
    ``(x, y) -> z``) stops the vehicle on the surface.
    """

    def __init__(self, position_m, params: QuadrotorParams = QuadrotorParams(),
                 gains: AutopilotGains = AutopilotGains(), rng=None, yaw_rad: float = 0.0):
        self.p = np.array(position_m, dtype=float)
        self.v = np.zeros(3)
        self.rpy = np.array([0.0, 0.0, yaw_rad])
        self.w = np.zeros(3)
        self.params = params
        self.gains = gains
        self.rng = as_rng(rng)
        self.integ = np.zeros(3)
        self.t = 0.0
        self.landed = False
        self._p_meas_prev = None
        self._v_est = np.zeros(3)

    # ------------------------------------------------------------------ sensing
    def mocap(self) -> tuple[np.ndarray, float]:
        """Motion-capture position and heading, with noise."""
        pr = self.params
        return (self.p + self.rng.normal(0.0, pr.mocap_sigma_m, 3),
                float(self.rpy[2] + self.rng.normal(0.0, pr.mocap_heading_sigma_rad)))

    def measured_pose(self) -> Pose:
        p, yaw = self.mocap()
        # roll and pitch from the on-board IMU, assumed exact at hover
        return Pose(tuple(p), (float(self.rpy[0]), float(self.rpy[1]), yaw))

    def pose(self) -> Pose:
        return Pose(tuple(self.p), tuple(self.rpy))

    # ------------------------------------------------------------------ control + dynamics
    def step(self, setpoint_m, yaw_setpoint_rad: float = 0.0, ground_z=None):
        pr, k = self.params, self.gains
        dt = pr.dt_s
        if self.landed:
            self.t += dt
            return
        p_meas, yaw_meas = self.mocap()
        if self._p_meas_prev is None:
            self._p_meas_prev = p_meas
        # velocity from differenced motion capture, low-passed (tau = 0.05 s)
        raw = (p_meas - self._p_meas_prev) / dt
        a_lp = dt / (0.05 + dt)
        self._v_est = (1 - a_lp) * self._v_est + a_lp * raw
        self._p_meas_prev = p_meas
        e = np.asarray(setpoint_m, float) - p_meas
        # speed-limited position loop: the proportional term saturates at max_speed
        kp = np.array([k.kp_xy, k.kp_xy, k.kp_z])
        kd = np.array([k.kd_xy, k.kd_xy, k.kd_z])
        ki = np.array([k.ki_xy, k.ki_xy, k.ki_z])
        v_des = np.clip(kp / kd * e, -k.max_speed_m_s, k.max_speed_m_s)
        self.integ = np.clip(self.integ + e * dt, -0.5, 0.5)
        a_des = kd * (v_des - self._v_est) + ki * self.integ
        # thrust and attitude for the desired acceleration (small-angle inversion)
        yaw = yaw_meas
        ax, ay, az = a_des
        thrust = pr.mass_kg * (G + az) / max(math.cos(self.rpy[0]) * math.cos(self.rpy[1]), 0.5)
        thrust = min(max(thrust, 0.0), pr.max_thrust_n)
        roll_d = (ax * math.sin(yaw) - ay * math.cos(yaw)) / G
        pitch_d = (ax * math.cos(yaw) + ay * math.sin(yaw)) / G
        roll_d = min(max(roll_d, -pr.max_tilt_rad), pr.max_tilt_rad)
        pitch_d = min(max(pitch_d, -pr.max_tilt_rad), pr.max_tilt_rad)
        yaw_err = (yaw_setpoint_rad - yaw + math.pi) % (2 * math.pi) - math.pi
        I = np.asarray(pr.inertia_kgm2)
        ang_acc = np.array([k.kp_att * (roll_d - self.rpy[0]) - k.kd_att * self.w[0],
                            k.kp_att * (pitch_d - self.rpy[1]) - k.kd_att * self.w[1],
                            k.kp_yaw * yaw_err - k.kd_yaw * self.w[2]])
        tau = I * ang_acc + np.cross(self.w, I * self.w)
        # rigid-body dynamics
        R = rotation_rpy(*self.rpy)
        acc = (R[:, 2] * thrust - np.array([0.0, 0.0, pr.mass_kg * G]) - pr.drag_ns_per_m * self.v) / pr.mass_kg
        self.w = self.w + dt * (tau - np.cross(self.w, I * self.w)) / I
        phi, theta = self.rpy[0], self.rpy[1]
        # body rates -> Euler angle rates (Z-Y-X)
        ct = max(math.cos(theta), 1e-6)
        E = np.array([[1.0, math.sin(phi) * math.tan(theta), math.cos(phi) * math.tan(theta)],
                      [0.0, math.cos(phi), -math.sin(phi)],
                      [0.0, math.sin(phi) / ct, math.cos(phi) / ct]])
        self.rpy = self.rpy + dt * (E @ self.w)
        self.v = self.v + dt * acc
        self.p = self.p + dt * self.v
        self.t += dt
        if ground_z is not None:
            gz = ground_z(self.p[0], self.p[1])
            if self.p[2] <= gz and self.v[2] <= 0.0:
                self.p[2] = gz
                self.v[:] = 0.0
                self.w[:] = 0.0
                self.landed = True

    def fly_to(self, setpoint_m, *, tol_m: float = 0.03, settle_s: float = 0.5,
               timeout_s: float = 15.0, ground_z=None, trace=None) -> bool:
        """Fly until within ``tol_m`` (and slow) for ``settle_s``; False on timeout."""
        steady = 0.0
        t_end = self.t + timeout_s
        while self.t < t_end:
            self.step(setpoint_m, 0.0, ground_z)
            if trace is not None:
                trace.append((self.t, *self.p))
            close = np.linalg.norm(self.p - setpoint_m) < tol_m and np.linalg.norm(self.v) < 0.1
            steady = steady + self.params.dt_s if close else 0.0
            if steady >= settle_s or self.landed:
                return not self.landed or np.linalg.norm(self.p - setpoint_m) < tol_m
        return False
