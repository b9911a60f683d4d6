"""The lab's double-pendulum plant (``double_pendulum.model.plant.DoublePendulumPlant``, its
"UnderactuatedLecture" formulas), written out for one state: the oracle the RealAIGym simulations are checked
against."""

import math

import numpy as np

from train import realaigym, robustness

(M1, M2), (L1, _), (R1, R2), (I1, I2), G = (realaigym.ROBOT[k] for k in ("mass", "length", "com", "inertia",
                                                                      "gravity"))


def lab_rhs(x, u, m, r, inertia, b, cf, ir, actuated):
    """The lab's ``DoublePendulumPlant.rhs`` ("UnderactuatedLecture" formulas, gear ratio 6), for one run."""
    (q1, q2, v1, v2), gr = x, robustness.GEAR_RATIO
    c2, s2 = math.cos(q2), math.sin(q2)
    k = m[1] * L1 * r[1]
    m01 = inertia[1] + k * c2 - gr * ir
    M = np.array([[inertia[0] + inertia[1] + m[1] * L1**2 + 2 * k * c2 + gr**2 * ir + ir, m01],
                  [m01, inertia[1] + gr**2 * ir]])
    C = np.array([[-2 * k * s2 * v2, -k * s2 * v2], [k * s2 * v1, 0.0]])
    Gv = np.array([-m[0] * G * r[0] * math.sin(q1) - m[1] * G * (L1 * math.sin(q1) + r[1] * math.sin(q1 + q2)),
                   -m[1] * G * r[1] * math.sin(q1 + q2)])
    v = np.array([v1, v2])
    F = b * v + cf * np.arctan(100 * v)
    acc = np.linalg.solve(M, Gv + actuated * u - C @ v - F)
    return np.concatenate([v, acc])


def lab_rk4(x, u, dt, *args):
    """The lab's ``Simulator.step`` with ``integrator="runge_kutta"``."""
    k1 = lab_rhs(x, u, *args)
    k2 = lab_rhs(x + 0.5 * dt * k1, u, *args)
    k3 = lab_rhs(x + 0.5 * dt * k2, u, *args)
    k4 = lab_rhs(x + dt * k3, u, *args)
    return x + dt * (k1 + 2 * (k2 + k3) + k4) / 6
