"""Model fitting: learn a planar chain's physical parameters from recorded motion through the physics.

The fit backpropagates through variational-integrator rollouts (multiple shooting: short windows that start at
the recorded angles, each with a fitted initial velocity; implicit gradients through every DEL step).

Identifiability: joint-space data determine the dynamics, and a serial chain's dynamics depend on its
parameters only through the *base parameters*. For the double pendulum with known link lengths (links along
-y at q = 0, COM offsets ``a_i = (x_i, y_i)`` in the link frames) they are

- ``Z1 = I1 + m1 |a1|² + m2 l1²`` and ``Z2 = I2 + m2 |a2|²`` (rotational inertias about the joints),
- ``h2 = m2 a2`` (2 numbers: link 2's first moment, in M's coupling term and in gravity),
- ``h1 = m1 a1 + m2 (0, -l1)`` (2 numbers: link 1's first moment including link 2's mass at the elbow),
- the damping ``d1, d2``.

``m1``, ``a1``, ``I1`` separately (and ``m2`` apart from ``a2``, ``I2``) are not identifiable: the fit is judged
on ``M(q)``, ``G(q)`` and the base parameters. :func:`base_parameters` computes them for n = 2.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ._batch import check_number
from .chain import PlanarChain, SerialChain, SpatialChain
from .integrators import VariationalIntegrator

__all__ = ["Motion", "load_motion", "fit_planar_chain", "FitResult", "save_chain", "load_chain",
           "base_parameters", "hanging_chain", "relative_errors", "simulate_motion"]


@dataclass
class Motion:
    """Recorded motion: ``t (T,)`` s (uniform), ``q (T, n)`` rad, ``tau (T, n)`` N·m held over each interval,
    optional ``qd (T, n)`` rad/s."""

    t: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    qd: np.ndarray | None = None

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])


def load_motion(source) -> Motion:
    """Load and validate a motion file (``.npz`` with ``t``, ``q``, ``tau``, optional ``qd``) or a dict.

    Raises ``ValueError`` naming the problem: a missing key, mismatched lengths, a non-finite value, or a
    time vector that is not strictly increasing and uniform.
    """
    if isinstance(source, (str, Path)):
        path = Path(source)
        if not path.exists():
            raise ValueError(f"data file {str(path)!r} does not exist")
        try:
            data = dict(np.load(path))
        except Exception as e:  # noqa: BLE001 - report any unreadable file the same way
            raise ValueError(f"data file {str(path)!r} is not a readable .npz file: {e}") from e
    else:
        data = dict(source)
    for key in ("t", "q", "tau"):
        if key not in data:
            raise ValueError(f"data is missing key {key!r} (needs 't' (T,), 'q' (T, n), 'tau' (T, n); "
                             f"got {sorted(data)})")
    for key in ("t", "q", "tau", "qd"):
        x = data.get(key)
        if x is not None and (not np.issubdtype(np.asarray(x).dtype, np.number) or np.iscomplexobj(x)):
            raise ValueError(f"{key} must hold real numbers, got dtype {np.asarray(x).dtype}")
    t = np.asarray(data["t"], dtype=np.float64)
    q = np.asarray(data["q"], dtype=np.float64)
    tau = np.asarray(data["tau"], dtype=np.float64)
    qd = None if data.get("qd") is None else np.asarray(data["qd"], dtype=np.float64)
    if t.ndim != 1 or t.shape[0] < 3:
        raise ValueError(f"t must have shape (T,) with T >= 3, got {t.shape}")
    T = t.shape[0]
    if q.ndim != 2 or q.shape[0] != T or q.shape[1] == 0:
        raise ValueError(f"q must have shape (T, n) = ({T}, n) with n >= 1 to match t, got {q.shape}")
    for name, x in (("tau", tau), ("qd", qd)):
        if x is not None and x.shape != q.shape:
            raise ValueError(f"{name} must have the shape of q {q.shape}, got {x.shape}")
    for name, x in (("t", t), ("q", q), ("tau", tau), ("qd", qd)):
        if x is not None and not np.isfinite(x).all():
            rows = np.flatnonzero(~np.isfinite(x).reshape(T, -1).all(-1))[:5].tolist()
            raise ValueError(f"{name} contains NaN or inf (rows {rows})")
    dts = np.diff(t)
    if (dts <= 0).any() or np.abs(dts - dts.mean()).max() > 1e-6 * dts.mean():
        raise ValueError("t must be strictly increasing with a uniform step")
    return Motion(t, q, tau, qd)


def hanging_chain(lengths, mass, com, inertia, damping=None, gravity=9.81) -> PlanarChain:
    """A planar chain with links along -y at ``q = 0`` (joint i+1 at ``(0, -l_i)`` in link i's frame) and COM
    offsets ``com (n, 2)`` in the link frames: ``b_i = (0, -l_i) - a_i``. Tensors keep their graph."""
    com = torch.as_tensor(com)
    ln = torch.as_tensor(lengths, dtype=com.dtype)
    tip = torch.stack([torch.zeros_like(ln), -ln], dim=-1)
    g = torch.tensor([0.0, -float(gravity)], dtype=com.dtype)
    return PlanarChain(com, tip - com, mass, inertia, gravity=g, damping=damping)


def base_parameters(chain: PlanarChain) -> dict:
    """The identifiable combinations of a 2-link hanging chain (module docstring): Z1, Z2, h1, h2, d."""
    if chain.num_dof != 2:
        raise ValueError(f"base_parameters is written for 2-link chains, got {chain.num_dof} links")
    m, J, a = chain.mass.detach(), chain.inertia.detach(), chain.a.detach()
    l1 = -(chain.a[0] + chain.b[0]).detach()[1]  # joint 2 sits at (0, -l1) in link 1's frame
    h1 = m[0] * a[0] + m[1] * torch.stack([torch.zeros_like(l1), -l1])
    return {"Z1": float(J[0] + m[0] * a[0].dot(a[0]) + m[1] * l1**2), "Z2": float(J[1] + m[1] * a[1].dot(a[1])),
            "h1x": float(h1[0]), "h1y": float(h1[1]), "h2x": float(m[1] * a[1, 0]), "h2y": float(m[1] * a[1, 1]),
            "d1": float(chain.damping[0]), "d2": float(chain.damping[1])}


@dataclass
class FitResult:
    chain: PlanarChain
    loss: float
    holdout_rms: float
    history: list
    wall_time: float


class _Model(nn.Module):
    """Unconstrained parameters of a hanging planar chain: log-masses, COM offsets, log-inertias, damping."""

    def __init__(self, lengths, n):
        super().__init__()
        ln = torch.as_tensor(lengths, dtype=torch.float64)
        self.lengths = ln
        self.log_m = nn.Parameter(torch.zeros(n, dtype=torch.float64))
        self.com = nn.Parameter(torch.stack([torch.zeros_like(ln), -ln / 2], -1))
        self.log_J = nn.Parameter(torch.log(ln**2 / 12))
        self.d_raw = nn.Parameter(torch.full((n,), -4.0, dtype=torch.float64))  # softplus -> ~0.018

    def chain(self, gravity):
        return hanging_chain(self.lengths, torch.exp(self.log_m), self.com, torch.exp(self.log_J),
                             damping=nn.functional.softplus(self.d_raw), gravity=gravity)


def _derivatives(q: np.ndarray, dt: float, half: int = 3):
    """Velocity and acceleration by local quadratic fits over 2·half + 1 samples (robust to angle noise)."""
    T = q.shape[0]
    vel, acc = np.zeros_like(q), np.zeros_like(q)
    for k in range(T):
        lo, hi = max(0, k - half), min(T, k + half + 1)
        s = (np.arange(lo, hi) - k) * dt
        A = np.stack([np.ones_like(s), s, s**2], -1)
        coef = np.linalg.lstsq(A, q[lo:hi], rcond=None)[0]
        vel[k], acc[k] = coef[1], 2 * coef[2]
    return vel, acc


def check_fit_settings(*, window, iters, id_iters, lbfgs_iters, holdout, gravity, lr=0.01):
    """The fit's settings, validated (``ValueError`` naming the setting): ``(window, iters, id_iters,
    lbfgs_iters, holdout, gravity, lr)``."""
    window = check_number(window, "window", integer=True, minimum=2)
    iters, id_iters, lbfgs_iters = (check_number(v, k, integer=True, minimum=0) for k, v in
                                    (("iters", iters), ("id_iters", id_iters), ("lbfgs_iters", lbfgs_iters)))
    if iters + id_iters + lbfgs_iters == 0:
        raise ValueError("iters, id_iters and lbfgs_iters are all 0: nothing would be fitted")
    holdout = check_number(holdout, "holdout (s)", minimum=0)
    return (window, iters, id_iters, lbfgs_iters, holdout, check_number(gravity, "gravity"),
            check_number(lr, "lr", minimum=0, strict=True))


def fit_planar_chain(motion: Motion, lengths, *, gravity: float = 9.81, window: int = 50, iters: int = 100,
                     lr: float = 0.01, id_iters: int = 1500, lbfgs_iters: int = 40, holdout: float = 1.0,
                     log=print) -> FitResult:
    """Fit a hanging planar chain's masses, COM offsets, inertias and damping to ``motion``.

    Args:
        motion: recorded motion (:func:`load_motion`); the last ``holdout`` seconds are kept out of the fit.
        lengths: ``(n,)`` known link lengths, m.
        window: shooting-window length in samples; iters: shooting Adam iterations; lr: their step size;
        id_iters: iterations of the equation-error stage that initializes the shooting;
        lbfgs_iters: L-BFGS iterations polishing the shooting loss after Adam (0: none).
        log: progress printer (``None`` for quiet).
    Returns: :class:`FitResult` with the chain, the final training loss (mean squared angle error, rad²) and
    the RMS error (rad) of predicting the held-out part from the last fitted window's state.
    """
    window, iters, id_iters, lbfgs_iters, holdout, gravity, lr = check_fit_settings(
        window=window, iters=iters, id_iters=id_iters, lbfgs_iters=lbfgs_iters, holdout=holdout, gravity=gravity,
        lr=lr)
    t0 = time.perf_counter()
    q = torch.as_tensor(motion.q)
    tau = torch.as_tensor(motion.tau)
    T, n = q.shape
    if len(lengths) != n:
        raise ValueError(f"lengths must have {n} entries (one per joint in the data), got {len(lengths)}")
    dt = motion.dt
    t_train = T - round(holdout / dt)
    starts = list(range(0, t_train - window, window))
    if len(starts) < 2:
        raise ValueError(f"data too short: {T} samples leave {len(starts)} windows of {window} for fitting")
    qd_est = torch.as_tensor(motion.qd if motion.qd is not None else _derivatives(motion.q, dt)[0])
    idx = torch.tensor(starts)
    seg = idx[:, None] + torch.arange(window + 1)
    q_seg, tau_seg = q[seg], tau[seg[:, :-1]]
    model = _Model(lengths, n)
    history = []
    # stage 1, equation error: inverse dynamics on smoothed velocities/accelerations (cheap, no rollouts)
    # brings the parameters near the optimum; stage 2, multiple shooting through the integrator, removes
    # the bias that differentiating noisy angles leaves
    qd_s, qdd_s = (torch.as_tensor(x) for x in _derivatives(motion.q, dt, half=8))
    scale = tau.abs().mean() + 1e-9
    opt = torch.optim.Adam(model.parameters(), lr=0.05)
    for _ in range(id_iters):
        opt.zero_grad()
        ch = model.chain(gravity)
        loss = (((ch.inverse_dynamics(q, qd_s, qdd_s) - tau) / scale) ** 2).mean()
        loss.backward()
        opt.step()
    if log is not None:
        log(f"  equation-error fit: loss {loss.item():.3e} ({time.perf_counter() - t0:.1f} s)")
    qd0 = nn.Parameter(qd_est[idx].clone())

    def shooting_loss():
        """Mean squared angle error of all windows simulated from their starts (rad²)."""
        vi = VariationalIntegrator(model.chain(gravity), dt, on_failure="flag")
        return ((vi.rollout(q_seg[:, 0], qd0, tau_seg).q - q_seg) ** 2).mean()

    opt = torch.optim.Adam([*model.parameters(), qd0], lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, iters, eta_min=lr / 30)
    for it in range(iters):
        opt.zero_grad()
        loss = shooting_loss()
        loss.backward()
        opt.step()
        sched.step()
        history.append(loss.item())
        if log is not None and (it % 10 == 0 or it == iters - 1):
            log(f"  shooting iter {it:4d}  loss {loss.item():.3e} rad²  ({time.perf_counter() - t0:.0f} s)")
    if lbfgs_iters > 0:
        # stage 3: quasi-Newton polish of the same shooting loss (Adam's last steps crawl on its narrow valleys)
        params = [*model.parameters(), qd0]
        # the loss is ~1e-6 rad² (the noise floor): the default tolerances (1e-9 change) would stop it at once
        lb = torch.optim.LBFGS(params, lr=1.0, max_iter=lbfgs_iters, history_size=20, line_search_fn="strong_wolfe",
                               tolerance_grad=1e-14, tolerance_change=1e-16)

        def closure():
            lb.zero_grad()
            loss = shooting_loss()
            loss.backward()
            return loss

        history.append(lb.step(closure).item())
        history.append(closure().item())
        if log is not None:
            log(f"  L-BFGS polish: loss {history[-1]:.3e} rad²  ({time.perf_counter() - t0:.0f} s)")
    chain = model.chain(gravity)
    with torch.no_grad():
        k = starts[-1]
        pred = VariationalIntegrator(chain, dt, on_failure="flag").rollout(q[k], qd0[-1], tau[k : T - 1]).q
        err = pred[t_train - k :] - q[t_train:]
        rms = float(torch.sqrt((err**2).mean()))
    detached = hanging_chain(model.lengths, torch.exp(model.log_m).detach(), model.com.detach(),
                             torch.exp(model.log_J).detach(), nn.functional.softplus(model.d_raw).detach(),
                             gravity=gravity)
    return FitResult(detached, history[-1], rms, history, time.perf_counter() - t0)


def _tolist(t: torch.Tensor):
    return t.detach().cpu().to(torch.float64).tolist()


def save_chain(chain: SerialChain, path, **extra) -> None:
    """Write a chain (and any JSON-serialisable ``extra`` entries) to a JSON file :func:`load_chain` reads."""
    d = {"type": type(chain).__name__, "a": _tolist(chain.a), "b": _tolist(chain.b), "mass": _tolist(chain.mass),
         "inertia": _tolist(chain.inertia), "gravity": _tolist(chain.gravity), "base": _tolist(chain.base),
         "damping": _tolist(chain.damping)}
    if isinstance(chain, SpatialChain):
        d.update(axes=_tolist(chain.axes), rotations=_tolist(chain.rotations))
    d.update(extra)
    Path(path).write_text(json.dumps(d, indent=2))


def load_chain(path) -> SerialChain:
    """The chain saved by :func:`save_chain` (or by ``train.fit_params``)."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{path}: no such file" if not p.exists() else f"{path}: not a file")
    try:
        d = json.loads(p.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a chain JSON file ({exc})") from None
    if not isinstance(d, dict):
        raise ValueError(f"{path}: must hold a JSON object, got {type(d).__name__}")
    kind = d.get("type")
    if kind not in ("PlanarChain", "SpatialChain"):
        raise ValueError(f"{path}: 'type' must be 'PlanarChain' or 'SpatialChain', got {kind!r}")
    keys = ["a", "b", "mass", "inertia", "gravity", "base", "damping"] + (["axes", "rotations"]
                                                                          if kind == "SpatialChain" else [])
    missing = [k for k in keys if k not in d]
    if missing:
        raise ValueError(f"{path}: missing {missing} (a {kind} file has {keys})")

    def f(k):
        try:
            return torch.tensor(d[k], dtype=torch.float64)
        except (TypeError, ValueError, RuntimeError):
            raise ValueError(f"{path}: {k!r} must be an array of numbers, got {d[k]!r}") from None

    try:
        common = {k: f(k) for k in keys[:7]}
        if kind == "PlanarChain":
            return PlanarChain(**common)
        return SpatialChain(axes=f("axes"), rotations=f("rotations"), **common)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def relative_errors(fit: SerialChain, truth: SerialChain, q: torch.Tensor) -> dict:
    """Max over the samples ``q`` of the relative error of ``M(q)`` (Frobenius) and of ``G(q)``."""
    Mf, Mt = fit.mass_matrix(q), truth.mass_matrix(q)
    Gf, Gt = fit.gravity_forces(q), truth.gravity_forces(q)
    m = (torch.linalg.matrix_norm(Mf - Mt) / torch.linalg.matrix_norm(Mt)).max()
    g = (torch.linalg.vector_norm(Gf - Gt, dim=-1) / torch.linalg.vector_norm(Gt, dim=-1).max()).max()
    return {"mass_matrix": float(m), "gravity": float(g)}



def simulate_motion(chain: SerialChain, seconds: float = 6.0, rate: float = 100.0, noise: float = 1e-3,
                    seed: int = 0, amplitude: float = 2.0) -> Motion:
    """Recorded-motion stand-in: the chain driven by random multisine torques (held per sample), simulated with
    the variational integrator, angles with Gaussian noise of ``noise`` rad."""
    seconds, rate = check_number(seconds, "seconds", minimum=0, strict=True), check_number(rate, "rate", minimum=0,
                                                                                               strict=True)
    noise, amplitude = check_number(noise, "noise", minimum=0), check_number(amplitude, "amplitude")
    g = np.random.default_rng(seed)
    T, n = round(seconds * rate) + 1, chain.num_dof
    t = np.arange(T) / rate
    freqs, phases = g.uniform(0.2, 2.0, (4, n)), g.uniform(0, 2 * np.pi, (4, n))
    tau = amplitude * np.sin(2 * np.pi * freqs[None] * t[:, None, None] + phases[None]).mean(1)
    with torch.no_grad():
        traj = VariationalIntegrator(chain, 1.0 / rate).rollout(torch.zeros(n, dtype=torch.float64),
                                                               torch.zeros(n, dtype=torch.float64),
                                                               torch.as_tensor(tau[:-1]))
    q = traj.q.numpy() + noise * g.standard_normal((T, n))
    return Motion(t, q, tau)
