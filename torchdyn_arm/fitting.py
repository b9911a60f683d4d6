"""Model fitting: learn a chain's physical parameters from recorded motion through the physics.

Works for any fixed-base chain (:class:`PlanarChain`, :class:`SpatialChain`, a URDF arm): the chain given as
the *template* supplies the kinematics (joint offsets, axes, frames, gravity), which stay fixed, and the
initial guess of the inertial parameters, which are fitted together with the joint damping.

The fit runs in the space of physically consistent parameters at every iterate (log-Cholesky pseudo-inertia,
:class:`~torchdyn_arm.identification.PhysicalParameters`) by *multiple shooting* through
variational-integrator rollouts: the data are cut into windows, each simulated through the DEL equations from
its own start state, and the parameters are fitted together with every window's start velocity (and, under
Levenberg–Marquardt, start angle) to the recorded angles. No velocity or acceleration is estimated from the
angles for the fit, so neither angle noise nor held-torque steps bias it (they bias the classical
inverse-dynamics least squares badly at 100 Hz: docs, Model fitting). The stages (``windows``) go from short
windows, whose loss is nearly quadratic in the parameters and forgives a poor initial guess, to long ones, which
see the parameters better. Each stage is solved by Levenberg–Marquardt where the chain's DEL step is compiled:
its Jacobian by central differences of the rollouts of every perturbed model, all simulated in one batch of the
fused kernels (the kernels take one parameter set per sample), and its normal equations solved with the windows'
start states eliminated (their blocks are independent). Elsewhere, L-BFGS with implicit gradients.

Identifiability: joint-space data determine the dynamics only through the *base parameters*
(:func:`~torchdyn_arm.identification.base_parameters`): for the double pendulum with known link lengths
``Z1 = I1 + m1 |a1|² + m2 l1²``, ``Z2 = I2 + m2 |a2|²``, ``h2 = m2 a2``, ``h1 = m1 a1 + m2 (0, -l1)`` and the
damping. The fit is judged on ``M(q)``, ``G(q)`` and the bias forces over the whole configuration space
(:func:`~torchdyn_arm.identification.dynamics_errors`).
"""

from __future__ import annotations

import functools
import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import torch

from . import calls, structure
from . import identification as ident
from . import shooting as S
from ._batch import check_number
from .chain import PlanarChain, SerialChain
from .chain_files import load_chain, save_chain
from .integrators import VariationalIntegrator
from .recordings import Motion, load_motion, load_motions  # noqa: F401  (fitting.load_motion stays importable)

__all__ = ["fit_chain", "fit_planar_chain", "FitResult", "ModelMismatchWarning", "save_chain", "load_chain",
           "hanging_chain", "planar_guess", "simulate_motion", "check_fit_settings", "WINDOW_SECONDS",
           "MISMATCH_RATIO"]


def hanging_chain(lengths, mass, com, inertia, damping=None, gravity=9.81) -> PlanarChain:
    """A planar chain with links along -y at ``q = 0`` (joint i+1 at ``(0, -l_i)`` in link i's frame) and COM
    offsets ``com (n, 2)`` in the link frames: ``b_i = (0, -l_i) - a_i``. Tensors keep their graph."""
    com = torch.as_tensor(com)
    ln = torch.as_tensor(lengths, dtype=com.dtype)
    tip = torch.stack([torch.zeros_like(ln), -ln], dim=-1)
    g = torch.tensor([0.0, -float(gravity)], dtype=com.dtype)
    return PlanarChain(com, tip - com, mass, inertia, gravity=g, damping=damping)


def _derivatives(q: np.ndarray, dt: float, half: int = 3):
    """Value, velocity and acceleration ``(3, T, n)`` by local quadratic fits over ``2·half + 1`` samples
    (Savitzky–Golay; robust to angle noise)."""
    T = q.shape[0]
    out = np.zeros((3, *q.shape))
    for k in range(T):
        lo, hi = max(0, k - half), min(T, k + half + 1)
        s = (np.arange(lo, hi) - k) * dt
        A = np.stack([np.ones_like(s), s, s**2], -1)
        coef = np.linalg.lstsq(A, q[lo:hi], rcond=None)[0]
        out[:, k] = coef[0], coef[1], 2 * coef[2]
    return out


def check_fit_settings(*, windows, iters, holdout, substeps=2, gravity=0.0):
    """The fit's settings, validated (``ValueError`` naming the setting): ``(windows, iters, holdout,
    substeps, gravity)`` with ``windows`` a tuple of increasing window lengths (samples); ``windows`` and
    ``iters`` may be None (the method's defaults)."""
    if isinstance(windows, (int, np.integer)):
        windows = (windows,)
    if windows is not None:
        windows = tuple(check_number(w, "windows", integer=True, minimum=2) for w in windows)
        if not windows or list(windows) != sorted(windows):
            raise ValueError(f"windows must be one or more increasing window lengths (samples), got {windows}")
    iters = None if iters is None else check_number(iters, "iters", integer=True, minimum=1)
    holdout = check_number(holdout, "holdout (s)", minimum=0)
    substeps = check_number(substeps, "substeps", integer=True, minimum=1)
    return windows, iters, holdout, substeps, check_number(gravity, "gravity")


@dataclass
class FitResult:
    """A fit's outcome.

    chain: the fitted chain (the template's kinematics, fitted inertial parameters and damping);
    loss: the final shooting loss (mean squared angle error, rad²); holdout_rms: RMS angle error (rad) of
    predicting the held-out part from the last fitted window's state; history: each stage's final loss;
    wall_time: s; base: the chain's base parameters; beta: their fitted values; beta_std: their standard
    deviations (the Gauss–Newton covariance of the Levenberg–Marquardt fit, or the least-squares regression's on
    the same data under L-BFGS: an estimate of their uncertainty from the noise, not from model error; NaN for
    a parameter at its bound, such as a damping fitted to 0);
    unexcited: names of the base parameters the data leave poorly determined (also warned about);
    noise: the recordings' angle noise variance (rad², mean over the joints;
    :func:`~torchdyn_arm.recordings.noise_level`); substeps: the integrator steps per sample used;
    torque_offset, torque_offset_std: the fitted torque offsets ``(n,)`` (N·m) and their standard deviations
    (Levenberg–Marquardt), with ``offsets=True``.
    """

    chain: SerialChain
    loss: float
    holdout_rms: float
    history: list
    wall_time: float
    base: ident.BaseParameters | None = None
    beta: torch.Tensor | None = None
    beta_std: torch.Tensor | None = None
    unexcited: list = field(default_factory=list)
    noise: float = float("nan")
    substeps: int = 2
    torque_offset: torch.Tensor | None = None
    torque_offset_std: torch.Tensor | None = None


class ModelMismatchWarning(UserWarning):
    """A fit ended far above the data's noise level: the model (or the integration) does not match the robot."""


#: a fit whose loss ends above this multiple of the angle noise variance warns (:class:`ModelMismatchWarning`)
MISMATCH_RATIO = 10.0
#: the default shooting stages' window durations (s) per method, turned into samples at the data's rate
WINDOW_SECONDS = {"lm": (0.1, 0.25, 0.5, 1.0), "lbfgs": (0.1, 0.25, 0.5)}


def fit_chain(motion, template: SerialChain, *, windows=None, iters: int | None = None,
              holdout: float = 1.0, substeps: int | str = "auto", method: str | None = None, compile: bool = True,
              offsets: bool = False, friction: bool = False, armature: bool = False, log=print) -> FitResult:
    """Fit a chain's inertial parameters (masses, COMs, inertias) and joint damping to recorded motion.

    Args:
        motion: one recording or several (:class:`~torchdyn_arm.recordings.Motion`, or anything
            :func:`~torchdyn_arm.recordings.load_motions` reads: paths of ``.npz``/CSV logs, dicts), on one sample
            period; each is cut into its own windows (none crosses from one recording to the next); the last
            ``holdout`` seconds of the last one are kept out of the fit.
        template: a chain with the robot's kinematics and an initial guess of its inertial parameters
            (for example ``SpatialChain.from_urdf``); its joint count must match the data's.
        windows: the shooting stages' window lengths (samples), increasing (module docstring); default
            :data:`WINDOW_SECONDS` at the data's rate: 0.1, 0.25, 0.5 and 1 s for ``"lm"`` (10, 25, 50, 100
            samples at 100 Hz, the settings measured; fixed sample counts at 250 Hz were too short to see gravity),
            the first three for ``"lbfgs"``;
        iters: iterations per stage, default 30 (``"lm"``) / 60 (``"lbfgs"``);
        substeps: integrator steps per data sample: the midpoint rule's O(h²) error at the data's rate is a
            model error that would bias the parameters. ``"auto"`` (default): the fewest of 2, 4, 8, 16 whose
            error over the longest windows, estimated on the template
            (:func:`~torchdyn_arm.shooting.choose_substeps`), stays within 0.3 of the angle noise;
        method: the optimizer of each stage (module docstring): ``"lm"``, Levenberg–Marquardt over the
            parameters and every window's start state, with a Jacobian by differences of rollouts of all the
            perturbed models in one batch on the fused DEL kernels; ``"lbfgs"``, L-BFGS with implicit
            gradients, the start angles held at the recorded samples; ``None`` (default): ``"lm"`` where the
            chain's DEL step runs on compiled kernels (``compile``), ``"lbfgs"`` otherwise (there the kernels
            would run eagerly, ~100x slower);
        compile: whether Levenberg–Marquardt's rollouts run on compiled fused kernels, for any chain (default
            True: a fit is a long job, and its kernels compile once per machine, where an L-BFGS fit of a 7-link
            arm is slower and less accurate: docs, Model fitting); ``False``: L-BFGS on the general
            code (no compiler needed). ``TORCHDYN_ARM_COMPILE=0`` turns compiling off as everywhere;
        offsets: also fit a constant torque offset per joint (N·m, added to the recorded torques: a torque
            sensor's bias, or a motor's current offset), reported in ``FitResult.torque_offset``;
        friction, armature: also fit each joint's Coulomb friction (N·m, smoothed over the template's
            ``friction_velocity``) and rotor inertia (kg·m²), non-negative, from the template's values
            (:mod:`torchdyn_arm.joints`); otherwise the template's are kept as they are;
        log: progress printer (``None`` for quiet).
    Returns: :class:`FitResult`. Every iterate is physically consistent (masses > 0, inertias with the
    triangle inequalities, damping ≥ 0). The excitation warning
    (:class:`~torchdyn_arm.identification.ExcitationWarning`) comes from the classical least squares on the same
    data (:func:`~torchdyn_arm.identification.least_squares`), and so do the base parameters' standard
    deviations under ``"lbfgs"``; under ``"lm"`` they are the fit's own (Gauss–Newton covariance). A final loss
    above :data:`MISMATCH_RATIO` times the angle noise variance (estimated from the recordings,
    :func:`~torchdyn_arm.recordings.noise_level`) warns :class:`ModelMismatchWarning`.
    """
    if not isinstance(template, SerialChain):
        raise ValueError(f"template must be a PlanarChain or SpatialChain, got {type(template).__name__}")
    if compile not in (True, False):
        raise ValueError(f"compile must be True or False, got {compile!r}")
    with_torques = structure.structure_of(template, (), tau=True)  # the fit's rollouts: no wrenches, held torques
    compiled = structure.worth_compiling(with_torques, compile, structure.step_size)
    if method is None:
        method = "lm" if compiled else "lbfgs"
    if method not in ("lm", "lbfgs"):
        raise ValueError(f"method must be 'lm', 'lbfgs' or None, got {method!r}")
    iters = iters if iters is not None else 30 if method == "lm" else 60
    auto = substeps == "auto"
    windows, iters, holdout, substeps, _ = check_fit_settings(windows=windows, iters=iters, holdout=holdout,
                                                              substeps=2 if auto else substeps)
    t0 = time.perf_counter()
    motions = load_motions(motion if isinstance(motion, (list, tuple)) else [motion])  # the boundary check
    dt = motions[0].dt
    if any(abs(m.dt / dt - 1) > 1e-6 for m in motions):
        raise ValueError(f"the recordings must share one sample period, got {[m.dt for m in motions]} s: load "
                         "them with torchdyn_arm.recordings.load_motions (it resamples them onto one)")
    if windows is None:  # the stages' durations, as measured at 100 Hz, in samples at the data's rate
        windows = tuple(max(2, round(w / dt)) for w in WINDOW_SECONDS[method])
    template = template.double()
    q = torch.as_tensor(np.concatenate([m.q for m in motions]))
    tau = torch.as_tensor(np.concatenate([m.tau for m in motions]))
    T, n = q.shape
    if template.num_dof != n:
        raise ValueError(f"the chain has {template.num_dof} joints but the data's q has {n} columns")
    lengths = [len(m.t) for m in motions]
    train = lengths[:-1] + [lengths[-1] - round(holdout / dt)]
    t_train = T - round(holdout / dt)  # the held-out samples are the last ones
    if len(S.windows(lengths, train, windows[-1])) < 2 or train[-1] - 1 < windows[-1]:
        raise ValueError(f"data too short: {T} samples ({holdout} s held out) leave fewer than 2 windows of "
                         f"{windows[-1]} samples for fitting (or none in the last recording, whose last "
                         f"{holdout} s are held out)")
    history = []
    say = (lambda msg: log(f"  {msg} ({time.perf_counter() - t0:.1f} s)")) if log is not None else (lambda m: None)
    train_rows = np.concatenate([np.arange(o, o + tr) for o, tr in
                                 zip(np.concatenate([[0], np.cumsum(lengths)[:-1]]), train, strict=True)])
    smooth = [_derivatives(m.q, dt, half=8) for m in motions]  # per recording: no filter across two of them
    _, qd_s, qdd_s = (torch.as_tensor(np.concatenate([d[i] for d in smooth]))[train_rows] for i in range(3))
    tau_s = torch.as_tensor(np.concatenate([_derivatives(m.tau, dt, half=8)[0] for m in motions]))[train_rows]
    # the classical estimate on the same data: its covariance is the uncertainty reported, and it warns about
    # the base parameters the data do not excite
    for name, flag in (("offsets", offsets), ("friction", friction), ("armature", armature)):
        if flag not in (True, False):
            raise ValueError(f"{name} must be True or False, got {flag!r}")
    joints = [k for k, on in (("armature", armature), ("friction", friction)) if on]
    ls = ident.least_squares(template, q[train_rows], qd_s, qdd_s, tau_s, joints=joints)
    qd_known = torch.as_tensor(np.concatenate([m.qd if m.qd is not None else _derivatives(m.q, dt, half=3)[1]
                                               for m in motions]))
    noise = [m.noise for m in motions if m.noise is not None]
    noise2 = float(np.mean(np.concatenate(noise) ** 2)) if noise else float("nan")  # rad², mean over joints
    model = ident.PhysicalParameters(template)

    if auto:
        def simulate(s, q0, qd0, taus):  # the template's rollouts as the fit will run them, at s substeps
            with torch.no_grad():
                if method == "lm":
                    return S.KernelRollout(template, dt, s, compiled)([template], q0[None], qd0[None], taus)[0][0]
                return S.held_rollout(template, q0, qd0, taus, dt=dt, substeps=s, compile=None if compile else False)[0]

        fast = S.fastest_windows(S.windows(lengths, train, windows[-1]), qd_known, windows[-1], 8)
        substeps, err = S.choose_substeps(simulate, q, qd_known, tau, fast, windows[-1],
                                        math.sqrt(noise2) if noise else 0.0)
        say(f"{substeps} integrator steps per sample (integration error ~{err:.1e} rad over {windows[-1]} samples)")
    # L-BFGS's rollouts: VariationalIntegrator's default policy (its gradients are the integrator's)
    rollout = functools.partial(S.held_rollout, dt=dt, substeps=substeps, compile=None if compile else False)
    kernels = S.KernelRollout(template, dt, substeps, compiled) if method == "lm" else None

    physics = S.Physics(template, model, offsets, joints=joints)
    theta_m = physics.vector()
    # window continuation: each stage starts from the previous one's parameters and fitted start states, so
    # the longer (better informed, less convex) windows start close to their optimum
    qd_est, q_est = qd_known, q
    for stage, length in enumerate(windows):
        idx = S.windows(lengths, train, length)
        seg = idx[:, None] + torch.arange(length + 1)
        shoot = S.Shooting(physics, rollout, q[seg], tau[seg[:, :-1]], kernels)
        if method == "lm":
            with torch.no_grad():
                start = torch.cat([theta_m, qd_est[idx].reshape(-1), q_est[idx].reshape(-1)])
                theta, loss = S.levenberg_marquardt(start, shoot.residual, shoot.normal, iters, say=say)
        else:  # the start angles stay at the recorded samples (L-BFGS fits them poorly: docs, Model fitting)
            start = torch.cat([theta_m, qd_est[idx].reshape(-1), q[idx].reshape(-1)])
            theta, loss = S.lbfgs(start, shoot.residual, iters, free=shoot.pm + len(idx) * n)
        theta_m, qd0, q0 = shoot.split(theta)
        history.append(loss)
        say(f"windows of {length:3d} samples: loss {loss:.3e} rad²")
        if stage == len(windows) - 1:
            break  # the hand-off rollout below only serves a next stage
        with torch.no_grad():
            fitted_q, fitted_qd = shoot.states(theta_m, q0, qd0)
            qd_est, q_est = qd_known.clone(), q.clone()
            covered = seg[:, :-1].reshape(-1)
            qd_est[covered] = fitted_qd[:, :-1].reshape(-1, n)
            q_est[covered] = fitted_q[:, :-1].reshape(-1, n)
    k = int(idx[-1])  # the last window: in the last recording, just before the held-out samples
    offset = physics.offsets(theta_m)
    with torch.no_grad():
        chain = physics(theta_m)
        tau = tau if offset is None else tau + offset
        # one sample: the general code is quicker than compiling batch-1 kernels, for the step (compile=False) and
        # for the core calls the rollout's velocities use (eager_code)
        with calls.eager_code():
            pred = S.held_rollout(chain, q0[-1], qd0[-1], tau[k : T - 1], dt=dt, substeps=substeps, compile=False)[0]
        err = pred[t_train - k :] - q[t_train:]
        rms = float(torch.sqrt((err**2).mean())) if err.numel() else float("nan")
        beta = ls.base.of(ident.inertial_parameters(chain, ls.base.joints))
        cov = S.model_covariance(shoot, theta) if method == "lm" else None
    beta_std = S.base_std(shoot, theta, ls.base, cov) if method == "lm" else ls.std
    offset_std = None
    if offset is not None and cov is not None:
        offset_std = torch.sqrt(torch.diagonal(cov)[-n:].clamp_min(0))
    if history[-1] > MISMATCH_RATIO * noise2:
        warnings.warn(f"the fit's final loss {history[-1]:.2e} rad² is {history[-1] / noise2:.0f} times the "
                      f"recordings' angle noise variance {noise2:.2e} rad² (estimated from the angles): the model "
                      f"does not match the robot (friction, rotor inertia, backlash, flexible links, a wrong "
                      f"template), or the integration is too coarse (substeps {substeps}; try more)",
                      ModelMismatchWarning, stacklevel=2)
    return FitResult(chain, history[-1], rms, history, time.perf_counter() - t0, ls.base, beta, beta_std,
                     ls.unexcited, noise2, substeps, None if offset is None else offset.detach(), offset_std)


def planar_guess(lengths, n: int | None = None, gravity: float = 9.81, name: str = "lengths") -> PlanarChain:
    """The initial guess for a hanging planar chain of known link ``lengths`` (m): 1 kg uniform rods with light
    damping (0.02 N·m·s/rad). ``ValueError`` (naming the argument as ``name``) unless the lengths are positive
    and, where ``n`` is given (the data's joint count), ``n`` of them."""
    n = len(lengths) if n is None else n
    if len(lengths) != n:
        raise ValueError(f"{name} must have {n} entries (one per joint in the data), got {len(lengths)}")
    if not all(float(v) > 0 for v in lengths):
        raise ValueError(f"{name} must be positive, got {list(lengths)}")
    ln = torch.as_tensor(lengths, dtype=torch.float64)
    return hanging_chain(ln, torch.ones(n, dtype=torch.float64), torch.stack([torch.zeros_like(ln), -ln / 2], -1),
                         ln**2 / 12, damping=torch.full((n,), 0.02, dtype=torch.float64), gravity=gravity)


def fit_planar_chain(motion, lengths, *, gravity: float = 9.81, **kwargs) -> FitResult:
    """:func:`fit_chain` for a hanging planar chain with known link ``lengths`` (m), from
    :func:`planar_guess`; ``motion`` one recording or several, as there. Keyword arguments go to
    :func:`fit_chain`."""
    check_number(gravity, "gravity")
    motions = load_motions(motion if isinstance(motion, (list, tuple)) else [motion])
    return fit_chain(motions, planar_guess(lengths, motions[0].q.shape[1], gravity), **kwargs)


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
