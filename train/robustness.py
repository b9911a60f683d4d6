"""The RealAIGym robustness protocol v2, every simulation of it in one batch.

The lab's protocol (``leaderboard/<robot>/robustness_v2/benchmark_controller.py`` and
``double_pendulum.analysis.benchmark`` of ``dfki-ric-underactuated-lab/double_pendulum``) swings the robot up
from hanging at rest for 10 s (RK4 at dt = 2 ms, the controller called every step) under six kinds of
disturbance, one at a time; a run succeeds when its final state is within ``EPSILON`` of the upright goal
(angles wrapped as the lab wraps them). The six tests, each a success fraction:

- ``model``: ten parameters of the plant varied one at a time over 21 values (motor inertia, ``m1 r1``, ``I1``,
  viscous and Coulomb friction of joint 1, ``m2 r2``, ``m2``, ``I2``, the frictions of joint 2);
- ``measurement_noise``: Gaussian noise on the measured velocities, σ over 21 values, 10 runs each;
- ``u_noise``: Gaussian noise on the active joint's torque, σ over 21 values, 10 runs each;
- ``u_responsiveness``: the motor follows ``u ← u_last + k (u_cmd - u_last)``, k over 21 values;
- ``delay``: the measured state ``d`` seconds old, d over 21 values;
- ``perturbation``: 50 random profiles of Gaussian torque pulses (3 per joint).

For the two noise tests a value passes where more than half of its runs succeed. The robustness score is the
mean of the six fractions. All 722 runs are one batch of :func:`simulate`: the plant's rigid-body dynamics are
the library's kernels (:mod:`torchdyn_arm.fused_core`) with one set of parameters per run
(:func:`torchdyn_arm.kernels.parameter_batch`); the lab's motor inertia and friction laws, which its plant adds,
are written here as the protocol defines them. Noise is drawn from a seeded generator, so a run is reproducible
but its noise is not the lab's (theirs comes from NumPy's global state).

From a shell, for a training run of the acrobot or pendubot mode (its ``config.json`` names the robot)::

    python -m train.robustness runs/<name>      # writes runs/<name>/robustness.json and robustness.png

A controller is ``u = controller(t, x)`` on a batch: ``x (N, 4)`` the measured states ``(q1, q2, q̇1, q̇2)``
(q = 0 hanging down), ``u (N, 2)`` the commanded torques (N·m), ``t`` the time (s); an optional ``reset()`` is
called before the batch starts.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from torchdyn_arm import aot, fused_core, kernels, structure

from .realaigym import DT, ROBOT, T_FINAL, TORQUE_LIMIT, active_joint

__all__ = ["GEAR_RATIO", "EPSILON", "VALUES", "TESTS", "MODEL_FIELDS", "SWEEPS", "Cases", "protocol_cases",
           "nominal_cases", "applied_limits", "plant_chains", "Loop", "simulate", "success", "scores",
           "run_protocol", "plot", "load_run", "main"]

GEAR_RATIO = 6.0  # the lab's plant default: the motor inertia enters M as Ir [[gr² + 1, -gr], [-gr, gr²]]
EPSILON = (0.35, 0.35, 1.0, 1.0)  # final-state tolerance on (q1 - π, q2, q̇1, q̇2), rad and rad/s
VALUES = 21  # values per varied quantity
REPETITIONS = 10  # runs per value of the noise tests
PERTURBATIONS = 50  # random perturbation profiles
TESTS = ("model", "measurement_noise", "u_noise", "u_responsiveness", "delay", "perturbation")
#: the ten varied model parameters and where each lives in :class:`Cases`: its field and joint (None: one
#: number per run); ``m1 r1`` and ``m2 r2`` vary the COM distance at the nominal mass
MODEL_FIELDS = {"Ir": ("motor_inertia", None), "m1r1": ("com", 0), "I1": ("inertia", 0), "b1": ("damping", 0),
                "cf1": ("coulomb", 0), "m2r2": ("com", 1), "m2": ("mass", 1), "I2": ("inertia", 1),
                "b2": ("damping", 1), "cf2": ("coulomb", 1)}
_MODEL_VARIATIONS = tuple(MODEL_FIELDS)
#: the values of the other varied quantities: velocity noise σ (rad/s), torque noise σ (N·m), responsiveness,
#: delay (s)
SWEEPS = {"measurement_noise": np.linspace(0.0, 0.5, VALUES), "u_noise": np.linspace(0.0, 1.1, VALUES),
          "u_responsiveness": np.linspace(0.1, 2.0, VALUES), "delay": np.linspace(0.0, 0.04, VALUES)}


def _relative(x0: float) -> np.ndarray:
    """The lab's ``get_par_list(x0, 0.75, 1.25, 21)``."""
    return np.linspace(0.75, 1.25, VALUES) * x0


@dataclass
class Cases:
    """The runs of the protocol, one row each (``N`` rows).

    ``test (N,)`` the test's name; ``value (N,)`` the index of the varied value within the test (runs of a noise
    test that share it are its repetitions); ``mass, com, inertia (N, 2)`` kg, m, kg·m² (inertia about the joint
    axis, the lab's convention); ``damping, coulomb (N, 2)`` N·m·s/rad and N·m; ``motor_inertia (N,)`` kg·m²;
    ``velocity_noise, torque_noise, response (N,)``; ``delay (N,)`` s; ``perturbation (N, 2, steps)`` N·m per
    step on each joint.
    """

    test: np.ndarray
    value: np.ndarray
    mass: np.ndarray
    com: np.ndarray
    inertia: np.ndarray
    damping: np.ndarray
    coulomb: np.ndarray
    motor_inertia: np.ndarray
    velocity_noise: np.ndarray
    torque_noise: np.ndarray
    response: np.ndarray
    delay: np.ndarray
    perturbation: np.ndarray

    def __len__(self) -> int:
        return len(self.test)

    def select(self, rows) -> Cases:
        """The runs ``rows`` (an index array or a boolean mask)."""
        return Cases(**{k: v[rows] for k, v in self.__dict__.items()})


def _times(dt: float = DT, t_final: float = T_FINAL) -> list[float]:
    """The lab's loop times: ``t`` starts at 0 and grows by ``dt`` while below ``t_final`` (floating point
    decides the count, as in its ``while self.t < tf``)."""
    ts, t = [], 0.0
    while t < t_final:
        ts.append(t)
        t += dt
    return ts


def _perturbations(rng: np.random.Generator, dt: float, t_final: float) -> np.ndarray:
    """One profile ``(2, steps)`` of the lab's ``get_random_gauss_perturbation_array`` (3 pulses per joint, at
    least 1 s apart, widths 0.05–0.1 s, amplitudes ±(0.5–5) N·m)."""
    per_joint, gap, sigma_range, amplitude_range = 3, 1.0, (0.05, 0.1), (0.5, 5.0)
    n = 2 * per_joint
    wiggle = (t_final - (n + 1) * gap) / n
    mu = np.cumsum(gap + rng.random(n) * wiggle)
    rng.shuffle(mu)
    mu = mu.reshape(2, per_joint)
    sigma = sigma_range[0] + rng.random((2, per_joint)) * (sigma_range[1] - sigma_range[0])
    span = amplitude_range[1] - amplitude_range[0]
    amplitude = rng.uniform(-span, span, size=(2, per_joint))
    amplitude += amplitude_range[0] * np.sign(amplitude)
    t = np.arange(0.0, t_final, dt)
    pulses = amplitude[..., None] * np.exp(-((t - mu[..., None]) ** 2) / (2 * sigma[..., None] ** 2))
    return pulses.sum(1)


def protocol_cases(seed: int = 0, dt: float = DT, t_final: float = T_FINAL) -> Cases:
    """All 722 runs of the protocol for the robot of :data:`train.realaigym.ROBOT` (no friction, damping or motor
    inertia in the nominal plant); ``seed`` draws the perturbation profiles."""
    m, r, inertia = (np.array(ROBOT[k], dtype=np.float64) for k in ("mass", "com", "inertia"))
    steps = len(np.arange(0.0, t_final, dt))  # the lab's perturbation arrays: one entry per step start
    rows: list[dict] = []

    def add(test, value, **change):
        row = {"test": test, "value": value, "mass": m.copy(), "com": r.copy(), "inertia": inertia.copy(),
               "damping": np.zeros(2), "coulomb": np.zeros(2), "motor_inertia": 0.0, "velocity_noise": 0.0,
               "torque_noise": 0.0, "response": 1.0, "delay": 0.0, "perturbation": None}
        for key, v in change.items():
            if isinstance(v, tuple):  # (joint, value)
                row[key][v[0]] = v[1]
            else:
                row[key] = v
        rows.append(row)

    variations = {"Ir": np.linspace(0.0, 1e-4, VALUES), "m1r1": _relative(m[0] * r[0]), "I1": _relative(inertia[0]),
                  "b1": np.linspace(-0.1, 0.1, VALUES), "cf1": np.linspace(-0.2, 0.2, VALUES),
                  "m2r2": _relative(m[1] * r[1]), "m2": _relative(m[1]), "I2": _relative(inertia[1]),
                  "b2": np.linspace(-0.1, 0.1, VALUES), "cf2": np.linspace(-0.2, 0.2, VALUES)}
    value = 0
    for name, (field, j) in MODEL_FIELDS.items():
        for v in variations[name]:
            x = v / m[j] if field == "com" else v
            add("model", value, **{field: x if j is None else (j, x)})
            value += 1
    for k, sigma in enumerate(SWEEPS["measurement_noise"]):
        for _ in range(REPETITIONS):
            add("measurement_noise", k, velocity_noise=sigma)
    for k, sigma in enumerate(SWEEPS["u_noise"]):
        for _ in range(REPETITIONS):
            add("u_noise", k, torque_noise=sigma)
    for k, response in enumerate(SWEEPS["u_responsiveness"]):
        add("u_responsiveness", k, response=response)
    for k, delay in enumerate(SWEEPS["delay"]):
        add("delay", k, delay=delay)
    rng = np.random.default_rng(seed)
    for k in range(PERTURBATIONS):
        add("perturbation", k, perturbation=_perturbations(rng, dt, t_final))
    zero = np.zeros((2, steps))
    columns = {key: np.array([row[key] if row[key] is not None else zero for row in rows]) for key in rows[0]}
    return Cases(**columns)


def nominal_cases(n: int) -> Cases:
    """``n`` runs of the nominal plant without any disturbance (no perturbation steps)."""
    m, r, inertia = (np.array(ROBOT[k], dtype=np.float64) for k in ("mass", "com", "inertia"))
    zeros, ones = np.zeros(n), np.ones(n)
    return Cases(test=np.full(n, "nominal"), value=np.arange(n), mass=np.tile(m, (n, 1)), com=np.tile(r, (n, 1)),
                 inertia=np.tile(inertia, (n, 1)), damping=np.zeros((n, 2)), coulomb=np.zeros((n, 2)),
                 motor_inertia=zeros, velocity_noise=zeros.copy(), torque_noise=zeros.copy(), response=ones,
                 delay=zeros.copy(), perturbation=np.zeros((n, 2, 0)))


def applied_limits(robot: str) -> tuple:
    """The torque limits ``(joint 1, joint 2)`` of ``robot`` (N·m): :data:`~train.realaigym.TORQUE_LIMIT` on the
    active joint, 0 on the passive one."""
    limits = [0.0, 0.0]
    limits[active_joint(robot)] = TORQUE_LIMIT
    return tuple(limits)


def plant_chains(cases: Cases):
    """One :class:`~torchdyn_arm.PlanarChain` per run with that run's rigid-body dynamics.

    A double pendulum's joint-space dynamics depend on its inertial parameters only through four base parameters
    ``(I1 + m2 l1², m1 r1 + m2 l1, I2, m2 r2)`` (inertias about the joints). Some varied runs (``m1 r1``, ``m2 r2``
    or ``m2`` raised, ``I2`` lowered) have no positive inertia about the COM for the link masses they name, so each
    chain is the physical one with the same base parameters: link 2's mass raised where needed (to 1.25
    ``(m2 r2)² / I2``), the difference moved to the tip of link 1, and link 1's mass raised likewise."""
    import torchdyn_arm as tda

    l1 = ROBOT["length"][0]
    chains = []
    for m, r, inertia in zip(cases.mass, cases.com, cases.inertia, strict=True):
        theta1, theta2 = inertia[0] + m[1] * l1**2, m[0] * r[0] + m[1] * l1
        theta3, theta4 = inertia[1], m[1] * r[1]
        m2 = max(m[1], 1.25 * theta4**2 / theta3)
        i1, h1 = theta1 - m2 * l1**2, theta2 - m2 * l1
        m1 = max(m[0], 1.25 * h1**2 / i1)
        com = (h1 / m1, theta4 / m2)
        com_inertia = (i1 - m1 * com[0] ** 2, theta3 - m2 * com[1] ** 2)
        chains.append(tda.double_pendulum(masses=(m1, m2), lengths=ROBOT["length"], com=com, inertia=com_inertia,
                                          gravity=ROBOT["gravity"]))
    return chains


class _Plant:
    """``ẍ`` of the protocol's plant for a batch of runs: ``q̈ = (M + M_r)⁻¹ (B u - c - b q̇ - c_f atan(100 q̇))``
    with ``M`` and ``c = C q̇ + G`` the library's kernels on each run's chain, ``M_r`` the lab's motor-inertia
    term and ``B`` zeroing the passive joint (so a perturbation on it has no effect, as in the lab's plant)."""

    def __init__(self, cases: Cases, limits: tuple, like: torch.Tensor):
        chains = plant_chains(cases)
        self.st = structure.structure_of(chains[0])
        self.P = kernels.parameter_batch(chains, like, 1)
        t = lambda a: torch.as_tensor(a, dtype=like.dtype, device=like.device)
        ir, gr = t(cases.motor_inertia), GEAR_RATIO
        self.motor = torch.stack([torch.stack([ir * (gr**2 + 1), -ir * gr], -1),
                                  torch.stack([-ir * gr, ir * gr**2], -1)], -2)
        self.damping, self.coulomb = t(cases.damping), t(cases.coulomb)
        self.actuated = t([float(lim != 0.0) for lim in limits])

    def bias(self, q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """``c = C(q, q̇) q̇ + G(q)`` of every run ``(N, 2)`` (N·m); at ``v = 0`` the torque that holds ``q``."""
        return aot.call(fused_core.inverse_dynamics_kernel, "bias of the RealAIGym plants", self.st, self.P,
                        (q.t().contiguous(), v.t().contiguous(), None), (), False, batch=q.shape[0])

    def __call__(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        q, v = x[:, :2], x[:, 2:]
        M = aot.call(fused_core.mass_kernel, "mass of the RealAIGym plants", self.st, self.P,
                     (q.t().contiguous(),), (), batch=x.shape[0])
        rhs = u * self.actuated - self.bias(q, v) - self.damping * v - self.coulomb * torch.atan(100.0 * v)
        return torch.cat([v, torch.linalg.solve(M + self.motor, rhs)], -1)

    def rk4(self, x: torch.Tensor, u: torch.Tensor, h: float) -> torch.Tensor:
        k1 = self(x, u)
        k2 = self(x + 0.5 * h * k1, u)
        k3 = self(x + 0.5 * h * k2, u)
        k4 = self(x + h * k3, u)
        return x + h * (k1 + 2.0 * (k2 + k3) + k4) / 6.0


class Loop:
    """The protocol's simulator for a batch of runs, one step of ``dt`` at a time: :meth:`measure` gives the
    states the controller sees (the state ``int(d / dt) + 1`` records back, velocity noise), :meth:`advance`
    applies a command (responsiveness, torque noise on the active joint, the torque limits, then the
    perturbation) over an RK4 step. ``seed`` seeds the noise: each step draws ``(2, N, 2)`` standard normals,
    the measurement's then the torque's. ``start (N, 4)``: the initial states (default: hanging at rest)."""

    def __init__(self, cases: Cases, robot: str, seed: int = 0, dt: float = DT, start=None):
        if len(cases) == 0:
            raise ValueError("cases must hold at least one run, got none")
        self.cases, self.dt = cases, dt
        self.limits = np.array(applied_limits(robot))
        self.plant = _Plant(cases, tuple(self.limits), torch.zeros((), dtype=torch.float64))
        N = len(cases)
        self.rng = np.random.default_rng(seed)
        self.back = np.array([int(d / dt) + 1 for d in cases.delay])  # the lab's n_delay: 1 is the current state
        self.history = np.zeros((self.back.max(), N, 4))  # ring of the last states, newest at index k % len
        self.x = torch.zeros(N, 4, dtype=torch.float64)
        if start is not None:
            self.x[:] = torch.as_tensor(np.asarray(start, dtype=np.float64).reshape(N, 4))
        self.last = np.zeros((N, 2))  # the torque applied in the last step
        self.blown = np.zeros(N, dtype=bool)
        self.k = 0  # steps taken
        self._noise = None

    def measure(self) -> np.ndarray:
        """The measured states ``(N, 4)`` at the start of the next step."""
        N, k = len(self.cases), self.k
        self.history[k % len(self.history)] = self.x.numpy()
        measured = self.history[np.maximum(k + 1 - self.back, 0) % len(self.history), np.arange(N)].copy()
        self._noise = self.rng.standard_normal((2, N, 2))
        measured[:, 2:] += self.cases.velocity_noise[:, None] * self._noise[0]
        return measured

    def advance(self, u: np.ndarray, t: float) -> np.ndarray:
        """One RK4 step at time ``t`` (s) under the commanded torques ``u (N, 2)`` (after :meth:`measure`);
        returns the torques applied ``(N, 2)``. A run that blows up has failed; it rests at the bottom so that
        the controller sees numbers."""
        c, active = self.cases, self.limits != 0.0
        nu = self.last + c.response[:, None] * (u - self.last)
        nu = nu + (c.torque_noise[:, None] * active) * self._noise[1]
        nu = np.clip(nu, -self.limits, self.limits)
        index = int(t / self.dt)
        if index < c.perturbation.shape[-1]:
            nu = nu + c.perturbation[:, :, index]
        self.last = nu
        self.x = self.plant.rk4(self.x, torch.from_numpy(nu), self.dt)
        bad = ~torch.isfinite(self.x).all(-1)
        if bad.any():
            self.blown |= bad.numpy()
            self.x[bad] = 0.0
        self.k += 1
        return nu

    def final(self) -> np.ndarray:
        """The states ``(N, 4)`` now, ``inf`` for a run that blew up."""
        final = self.x.numpy().copy()
        final[self.blown] = np.inf
        return final


def simulate(controller, cases: Cases, robot: str, seed: int = 0, dt: float = DT, t_final: float = T_FINAL,
             progress=None, record: bool = False, start=None):
    """Every run of ``cases`` at once under ``controller`` (module docstring), the lab's simulator step by step
    (:class:`Loop`: the measurement, the controller, the applied torque, an RK4 step). Returns the final states
    ``(N, 4)`` (``inf`` for a run whose state stopped being finite); ``progress(k, steps)`` is called every 100
    steps. ``record``: also the trajectories, ``(final, t (steps,), x (N, steps, 4), u (N, steps, 2))`` with
    ``x`` the state at each step's start and ``u`` the torque applied during it (the rows of the lab's
    ``sim_swingup.csv``). ``start (N, 4)``: the initial states (default: hanging at rest, the protocol's)."""
    loop = Loop(cases, robot, seed, dt, start)
    ts = _times(dt, t_final)
    N, steps = len(cases), len(ts)
    if hasattr(controller, "reset"):
        controller.reset()
    xs, us = (np.zeros((N, steps, 4)), np.zeros((N, steps, 2))) if record else (None, None)
    for k, t in enumerate(ts):
        measured = loop.measure()
        u = np.asarray(controller(t, measured), dtype=np.float64).reshape(N, 2)
        if record:
            xs[:, k] = loop.x.numpy()
        nu = loop.advance(u, t)
        if record:
            us[:, k] = nu
        if progress is not None and k % 100 == 0:
            progress(k, steps)
    final = loop.final()
    return (final, np.array(ts), xs, us) if record else final


def success(final: np.ndarray) -> np.ndarray:
    """Whether each final state ``(N, 4)`` is within :data:`EPSILON` of the goal ``(π, 0, 0, 0)``, with
    ``q1 mod 2π`` and ``q2`` wrapped to [-π, π) (the lab's ``wrap_angles_top``)."""
    finite = np.isfinite(final).all(-1)
    final = np.where(finite[:, None], final, 0.0)
    q1 = np.mod(final[:, 0], 2 * np.pi)
    q2 = np.mod(final[:, 1] + np.pi, 2 * np.pi) - np.pi
    error = np.abs(np.stack([q1 - np.pi, q2, final[:, 2], final[:, 3]], -1))
    return finite & (error < np.array(EPSILON)).all(-1)


def scores(cases: Cases, succeeded: np.ndarray) -> dict:
    """The protocol's scores from each run's success: per test the fraction of values that pass (the noise
    tests: a value passes where more than half of its runs succeed), and ``"robustness"``, their mean."""
    out = {}
    for test in TESTS:
        mask = cases.test == test
        if not mask.any():
            continue
        values = cases.value[mask]
        rate = np.array([succeeded[mask][values == v].mean() for v in np.unique(values)])
        out[test] = float((rate > 0.5).mean() if test in ("measurement_noise", "u_noise") else rate.mean())
    out["robustness"] = float(np.mean([out[t] for t in TESTS if t in out]))
    return out


def run_protocol(controller, robot: str, seed: int = 0, progress=None, t_final: float = T_FINAL) -> dict:
    """The whole protocol for ``controller`` on ``robot``: ``{"scores": ..., "success": (722,) bools, "cases":
    Cases}`` (``t_final`` other than 10 s: a quick check, not the protocol's scores)."""
    cases = protocol_cases(seed, t_final=t_final)
    ok = success(simulate(controller, cases, robot, seed, t_final=t_final, progress=progress))
    return {"scores": scores(cases, ok), "success": ok, "cases": cases}


_AXIS_LABELS = {"measurement_noise": "velocity noise σ (rad/s)", "u_noise": "torque noise σ (N·m)",
                "u_responsiveness": "responsiveness k", "delay": "delay (s)"}


def plot(path, cases: Cases, succeeded: np.ndarray, title: str = "") -> None:
    """Write a figure of the protocol's outcome to ``path``: per varied quantity the success rate over its 21
    values (model parameters: one row each; perturbations: each profile's outcome)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    score = scores(cases, succeeded)
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5))
    model = cases.test == "model"
    grid = succeeded[model].reshape(len(_MODEL_VARIATIONS), VALUES).astype(float)
    ax = axes[0, 0]
    ax.imshow(grid, aspect="auto", cmap="RdYlGn", vmin=0, vmax=1, extent=(0.75, 1.25, len(grid) - 0.5, -0.5))
    ax.set_yticks(range(len(grid)), _MODEL_VARIATIONS)
    ax.set_xlabel("value / nominal (Ir: 0 to 1e-4 kg·m²; b, cf: −max to +max)")
    ax.set_title(f"model: {score['model']:.2f}")
    for ax, (test, values) in zip(axes.flat[1:5], SWEEPS.items(), strict=True):
        mask = cases.test == test
        rate = [succeeded[mask][cases.value[mask] == v].mean() for v in range(VALUES)]
        ax.plot(values, rate, "o-")
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel(_AXIS_LABELS[test])
        ax.set_ylabel("success rate")
        ax.set_title(f"{test}: {score[test]:.2f}")
    ax = axes[1, 2]
    ok = succeeded[cases.test == "perturbation"]
    ax.bar(range(len(ok)), ok.astype(float), color=np.where(ok, "tab:green", "tab:red"))
    ax.set_xlabel("perturbation profile")
    ax.set_yticks([0, 1], ["fail", "success"])
    ax.set_title(f"perturbation: {ok.mean():.2f}")
    fig.suptitle(f"{title} RealAIGym robustness v2: {score['robustness']:.3f}".strip())
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def load_run(ap: argparse.ArgumentParser, run: str, out: Path | None):
    """A command's ``RUN`` argument: ``(controller, robot, out)`` with the controller
    (:func:`torchdyn_arm.control.load_controller`), its robot (a TVLQR controller's active joint, a training
    run's actuation; anything but the acrobot or pendubot ends the command) and the output directory, made
    (``out``, else the run's directory, ``runs/<name>`` for a shipped controller)."""
    from torchdyn_arm.control import SHIPPED, TVLQRController, load_controller

    try:
        controller = load_controller(run)
    except ValueError as error:
        ap.error(str(error))
    if isinstance(controller, TVLQRController):
        robot = "acrobot" if controller.joint == 1 else "pendubot"
    elif run in SHIPPED:  # a shipped policy: realaigym-<robot>-sac[-lqr]
        robot = run.split("-")[1]
    else:
        robot = json.loads((Path(run) / "config.json").read_text()).get("env_kwargs", {}).get("actuation")
    if robot not in ("acrobot", "pendubot"):
        raise SystemExit(f"error: the protocol is for the acrobot or pendubot; {run} trained {robot!r}")
    out = out or (Path("runs") / run if run in SHIPPED else Path(run))
    out.mkdir(parents=True, exist_ok=True)
    return controller, robot, out


def main(argv=None) -> dict:
    """``python -m train.robustness RUN [--seed S] [--out DIR]``: the protocol for ``RUN``'s controller
    (:func:`torchdyn_arm.control.load_controller`: a training run, a ``python -m train.tvlqr`` run or a shipped
    controller's name such as ``realaigym-acrobot``); the robot is the run's actuation (the controller's active
    joint for a TVLQR controller). Writes ``robustness.json`` (the scores and each run's success) and
    ``robustness.png`` (:func:`plot`) to ``DIR`` (default: the run's directory, ``runs/<name>`` for a shipped
    controller), and prints the scores."""
    from tqdm import tqdm

    from torchdyn_arm.control import SHIPPED

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", help="a training run directory (config.json, model.zip), a python -m train.tvlqr run "
                    f"(controller.npz) or a shipped controller ({', '.join(sorted(SHIPPED))})")
    ap.add_argument("--seed", type=int, default=0, help="seeds the perturbation profiles and the noise")
    ap.add_argument("--seconds", type=float, default=T_FINAL, help="episode length (the protocol's: 10 s; shorter "
                    "runs are a quick check of the command, not scores)")
    ap.add_argument("--out", type=Path, default=None, help="output directory (default: the run's; runs/<name> "
                    "for a shipped controller)")
    args = ap.parse_args(argv)
    controller, robot, out = load_run(ap, args.run, args.out)
    bar = tqdm(total=len(_times(t_final=args.seconds)), unit="step", desc=f"{robot}: 722 runs")
    result = run_protocol(controller, robot, args.seed, progress=lambda k, steps: bar.update(k - bar.n),
                          t_final=args.seconds)
    bar.update(bar.total - bar.n)
    bar.close()
    cases = result["cases"]
    record = {"robot": robot, "seed": args.seed, "seconds": args.seconds, "scores": result["scores"],
              "runs": [{"test": str(t), "value": int(v), "success": bool(ok)}
                       for t, v, ok in zip(cases.test, cases.value, result["success"], strict=True)]}
    (out / "robustness.json").write_text(json.dumps(record, indent=1))
    plot(out / "robustness.png", cases, result["success"], title=robot)
    for name, score in result["scores"].items():
        print(f"{name:>18}: {score:.3f}")
    return result["scores"]


if __name__ == "__main__":
    main()
