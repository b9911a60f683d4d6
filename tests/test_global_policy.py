"""The ICRA 2025 global-policy protocol against a step-by-step port of the lab's reset wrapper, PID and simulator."""

import json
import math

import numpy as np
import pytest
from lab_plant import L1, G, lab_rk4

from train import global_policy, realaigym

(M1, M2), (R1, R2), INERTIA = (realaigym.ROBOT[k] for k in ("mass", "com", "inertia"))


class LabResetWrapper:
    """``GlobalPolicyTestingControllerV2`` around ``inner`` with its ``PointPIDController`` (``modulo_angles=False``)
    and ``AbstractController``'s gravity compensation, as the lab's ``simulation_v3`` builds it (seeded here)."""

    def __init__(self, inner, seed, n, t_max, reset_length=0.2, kp=10.0, ki=0.1, kd=1.0, pid_dt=0.001):
        np.random.seed(seed)
        self.random_states = np.random.uniform(0.0, 2 * np.pi, (10 * n + 1, 4))
        self.random_states -= np.pi
        self.random_states.T[2:] *= 0.0
        avg = t_max / float(n + 1)
        self.reset_times = np.linspace(avg, t_max - avg, n) + 2.0 * (np.random.rand(n) - 0.5)
        self.reset_times = np.append(self.reset_times, [np.inf], axis=0)
        self.inner, self.reset_length = inner, reset_length
        self.gains, self.pid_dt = (kp, ki, kd), pid_dt
        self.errors1, self.errors2 = [], []
        self.reset_timer, self.reset_counter, self.last_t, self.reset_mode = 0.0, 0, 0.0, False
        self.gravity_compensation = False
        self.intervals = []

    def pid(self, x):
        kp, ki, kd = self.gains
        e1, e2 = self.goal[0] - x[0], self.goal[1] - x[1]
        self.errors1.append(e1)
        self.errors2.append(e2)
        u = [kp * e1 + ki * np.sum(self.errors1) * self.pid_dt, kp * e2 + ki * np.sum(self.errors2) * self.pid_dt]
        if len(self.errors1) > 2:
            u[0] += kd * (self.errors1[-1] - self.errors1[-2]) / self.pid_dt
            u[1] += kd * (self.errors2[-1] - self.errors2[-2]) / self.pid_dt
        return np.clip(u, -6.0, 6.0)

    def __call__(self, x, t):
        if t >= self.reset_times[self.reset_counter] and not self.reset_mode:
            self.reset_mode, self.goal, self.reset_timer = True, self.random_states[self.reset_counter], 0.0
            self.gravity_compensation = True
            self.intervals.append([t, None])
            self.reset_counter += 1
        if self.reset_timer > self.reset_length and self.reset_mode:
            self.reset_mode, self.gravity_compensation = False, False
            self.intervals[-1][1] = t
        if self.reset_mode:
            u = self.pid(x)
            self.reset_timer += t - self.last_t
        else:
            u = np.asarray(self.inner(t, x), dtype=np.float64)
        self.last_t = t
        if self.gravity_compensation:  # -B G(q), the plant's gravity vector, B = I
            s1, s12 = math.sin(x[0]), math.sin(x[0] + x[1])
            u = u + np.array([M1 * G * R1 * s1 + M2 * G * (L1 * s1 + R2 * s12), M2 * G * R2 * s12])
        return u


class Swinging:
    """A deterministic controller on both joints that counts its calls."""

    def __init__(self):
        self.calls = 0

    def __call__(self, t, x):
        self.calls += 1
        return np.array([1.5 * math.sin(3.0 * t), 3.0 * math.cos(5.0 * t)]) - 0.3 * x[2:]


def lab_run(seed, t_final, resets, dt=0.002):
    inner = Swinging()
    wrapper = LabResetWrapper(inner, seed, resets, t_final)
    x, t, xs, ts = np.zeros(4), 0.0, [np.zeros(4)], [0.0]
    args = (realaigym.ROBOT["mass"], realaigym.ROBOT["com"], INERTIA, np.zeros(2), np.zeros(2), 0.0, np.ones(2))
    while t < t_final:
        u = np.clip(wrapper(x.copy(), t), -6.0, 6.0)
        x = lab_rk4(x, u, dt, *args)
        t += dt
        xs.append(x.copy())
        ts.append(t)
    return np.array(ts), np.array(xs), inner.calls, wrapper.intervals


def test_schedule_is_the_labs_draws():
    plan = global_policy.schedule(777)
    np.random.seed(777)
    states = np.random.uniform(0.0, 2 * np.pi, (151, 4)) - np.pi
    times = np.linspace(60 / 16, 60 - 60 / 16, 15) + 2.0 * (np.random.rand(15) - 0.5)
    np.testing.assert_array_equal(plan.targets, states[:, :2])
    np.testing.assert_array_equal(plan.times[:-1], times)
    assert plan.times[-1] == np.inf and len(plan.times) == 16
    assert (np.diff(plan.times[:-1]) > 0).all()  # 3.5 s apart, ±1 s of jitter each: in order


def test_batch_equals_the_labs_wrapper_run_by_run():
    seeds, t_final, resets = (3, 11), 3.0, 2
    t, xs, intervals = global_policy.simulate(Swinging(), seeds, resets, t_final)
    for i, seed in enumerate(seeds):
        lab_t, lab_x, calls, lab_intervals = lab_run(seed, t_final, resets)
        np.testing.assert_array_equal(t, lab_t)
        np.testing.assert_allclose(xs[i], lab_x, rtol=0, atol=1e-8)
        assert intervals[i] == lab_intervals and len(intervals[i]) == resets
        # the reset controller ran for 0.2 s each time (100 or 101 steps: where the timer's float sum passes
        # 0.2), the controller under test never meanwhile
        assert calls == len(t) - 1 - sum(round((b - a) / 0.002) for a, b in intervals[i])
        for a, b in intervals[i]:
            assert round((b - a) / 0.002) in (100, 101)
        assert np.abs(xs[i, :, 2:]).max() > 3.0  # the resets moved it: a real check of the PID's torque


def test_uptime_by_hand():
    up, down = [math.pi, 0.0], [0.0, 0.0]
    t = np.array([0.0, 0.5, 1.0, 2.0, 2.25])
    x = np.array([up, up, down, up, [math.pi, 1.0]])  # the last: tip at 0.2 + 0.3 cos(1) = 0.36 m < 0.45 m
    assert global_policy.uptime(t, x) == pytest.approx(0.5 + 1.0)
    assert global_policy.uptime(t[:2], x[:2]) == pytest.approx(0.5)  # the first sample has no Δt


def test_bad_inputs_are_clear_errors():
    with pytest.raises(ValueError, match="seeds"):
        global_policy.simulate(Swinging(), [])
    with pytest.raises(ValueError, match=r"\(T,\)"):
        global_policy.uptime(np.zeros(3), np.zeros((4, 4)))


def test_cli_scores_a_shipped_controller(tmp_path):
    scores = global_policy.main(["realaigym-pendubot", "--seeds", "5", "--seconds", "3", "--resets", "0",
                                 "--out", str(tmp_path)])
    record = json.loads((tmp_path / "global_policy.json").read_text())
    assert record["robot"] == "pendubot" and set(record["scores"]) == {"5"}
    assert 0.2 < scores[5] < 0.6  # its swing-up reaches the top in about 1.5 s and stays
    assert (tmp_path / "global_policy.png").stat().st_size > 10_000
