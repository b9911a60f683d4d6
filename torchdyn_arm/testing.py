"""Random chains with physically valid parameters, for tests, benchmarks and users' own checks."""

from __future__ import annotations

import numpy as np
import torch

from . import quaternion as quat
from .chain import PlanarChain, SpatialChain

__all__ = ["random_inertia", "random_planar_chain", "random_spatial_chain", "random_unit_quaternions", "held_torques",
           "mujoco_motion", "jittered_log", "pendulum_recording", "whole_space", "tracking_controller",
           "seven_joint_arm", "arm_recording", "workspace"]


def random_unit_quaternions(gen: torch.Generator, n: int) -> torch.Tensor:
    """``(n, 4)`` uniformly distributed unit quaternions (wxyz), float64."""
    q = torch.randn(n, 4, generator=gen, dtype=torch.float64)
    return q / q.norm(dim=-1, keepdim=True)


def random_inertia(gen: torch.Generator, n: int) -> torch.Tensor:
    """``(n, 3, 3)`` full inertias ``R diag(p) Rᵀ`` whose principal moments satisfy the triangle inequality."""
    p = 0.05 + 0.05 * torch.rand(n, 3, generator=gen, dtype=torch.float64)  # any two of [0.05, 0.1] >= the third
    R = quat.to_matrix(random_unit_quaternions(gen, n))
    return R @ torch.diag_embed(p) @ R.transpose(-1, -2)


def random_spatial_chain(n: int, seed: int = 0, rotations: bool = True, damping: bool = False) -> SpatialChain:
    """A random n-link SpatialChain: random axes, offsets (~0.3 m), masses in [0.5, 1.5] kg, full inertias."""
    gen = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=gen, dtype=torch.float64)
    u = lambda *s: torch.rand(*s, generator=gen, dtype=torch.float64)
    return SpatialChain(
        axes=r(n, 3), a=0.3 * r(n, 3), b=0.3 * r(n, 3), mass=0.5 + u(n), inertia=random_inertia(gen, n),
        base=0.1 * r(3), rotations=random_unit_quaternions(gen, n) if rotations else None,
        damping=0.1 * u(n) if damping else None,
    )


def random_planar_chain(n: int, seed: int = 0) -> PlanarChain:
    """A random n-link PlanarChain (offsets ~0.5 m, masses in [0.5, 1.5] kg, inertias in [0.05, 0.15])."""
    gen = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=gen, dtype=torch.float64)
    u = lambda *s: torch.rand(*s, generator=gen, dtype=torch.float64)
    return PlanarChain(a=0.5 * r(n, 2), b=0.5 * r(n, 2), mass=0.5 + u(n), inertia=0.05 + 0.1 * u(n))


def held_torques(steps: int, n: int, hold: int = 10, amplitude: float = 2.0, seed: int = 0):
    """``(steps, n)`` random torques (N·m), uniform in ``±amplitude`` and held for ``hold`` samples: the kind of
    input a user records when poking a robot. numpy float64."""
    g = np.random.default_rng(seed)
    levels = g.uniform(-amplitude, amplitude, (-(-steps // hold), n))
    return np.repeat(levels, hold, axis=0)[:steps]


def _mujoco_run(chain, tau, steps, timestep: float, substeps, q0=None, qd0=None):
    """MuJoCo (RK4 at ``timestep``) running ``chain`` under ``tau(k, q, qd)`` held over sample interval k of
    ``substeps[k]`` steps: the true angles ``(steps + 1, n)`` at the samples and the torques ``(steps, n)``.
    The chain's armature and damping are MuJoCo's; its smoothed Coulomb friction ``-f tanh(q̇ / v_s)`` is applied
    through ``qfrc_applied`` at the start of each step (MuJoCo's own ``frictionloss`` is turned off)."""
    import mujoco

    from .export import to_mjcf

    model = mujoco.MjModel.from_xml_string(to_mjcf(chain, timestep=timestep, integrator="RK4"))
    # the chain's smoothed Coulomb friction, applied as a force (held over each MuJoCo step) instead of
    # MuJoCo's constraint-based frictionloss, so that both engines simulate the same model
    model.dof_frictionloss[:] = 0.0
    friction = chain.friction.detach().double().numpy()
    speed = chain.friction_velocity.detach().double().numpy()
    data = mujoco.MjData(model)
    if q0 is not None:
        data.qpos[:] = q0
    if qd0 is not None:
        data.qvel[:] = qd0
    qs, taus = [data.qpos.copy()], []
    for k in range(steps):
        u = np.asarray(tau(k, data.qpos.copy(), data.qvel.copy()), dtype=np.float64)
        data.ctrl[:] = u
        taus.append(u)
        for _ in range(int(substeps[k])):
            data.qfrc_applied[:] = -friction * np.tanh(data.qvel / speed)
            mujoco.mj_step(model, data)
        qs.append(data.qpos.copy())
    if not np.isfinite(np.array(qs)).all():
        raise ValueError("the MuJoCo simulation diverged (non-finite state): lower the controller's gains or "
                         "the torques")
    return np.array(qs), np.array(taus)


def _controller(tau, steps):
    if callable(tau):
        if steps is None:
            raise ValueError("steps must be given with a controller tau")
        return tau, steps
    table = np.asarray(tau, dtype=np.float64)
    return (lambda k, q, qd: table[k]), len(table)


def mujoco_motion(chain, tau, steps: int | None = None, rate: float = 100.0, substeps: int = 10,
                  noise: float = 1e-3, seed: int = 0, q0=None, qd0=None):
    """Recorded motion made by an independent engine: ``chain`` exported to MuJoCo (RK4 at
    ``1 / (rate · substeps)`` s), driven by ``tau`` — an array ``(T - 1, n)`` of torques held per sample, or a
    controller ``tau(k, q, qd) -> (n,)`` called at each of ``steps`` samples with the true state — starting at
    ``q0`` (default 0) with velocity ``qd0`` (default rest), and its angles recorded at
    ``rate`` Hz with Gaussian noise of ``noise`` rad. Returns a :class:`~torchdyn_arm.recordings.Motion` (``tau``
    padded with its last row to ``T`` rows). Needs ``mujoco`` (the ``dev`` extra)."""
    from .recordings import Motion

    tau, steps = _controller(tau, steps)
    qs, taus = _mujoco_run(chain, tau, steps, 1.0 / (rate * substeps), [substeps] * steps, q0, qd0)
    q = qs + noise * np.random.default_rng(seed).standard_normal(qs.shape)
    return Motion(np.arange(len(qs)) / rate, q, np.concatenate([taus, taus[-1:]]))


def jittered_log(chain, tau, steps: int | None = None, interval=(0.002, 0.006), timestep: float = 5e-4,
                 noise: float = 1e-3, resolution: float | None = None, seed: int = 0, q0=None, qd0=None) -> dict:
    """A log like a real robot's: MuJoCo (RK4 at ``timestep`` s) driven by ``tau`` (as in :func:`mujoco_motion`,
    each torque held until the next sample), sampled at irregular instants — intervals drawn uniformly from
    ``interval`` (s, rounded to whole time steps) — with Gaussian angle noise of ``noise`` rad, angles
    quantized to ``resolution`` rad (an encoder's count; None: not quantized), and velocities as a logger computes
    them: the difference of the last two recorded angles over their interval (0 at the first sample).
    Returns ``{"t": (T,), "q": (T, n), "tau": (T, n), "qd": (T, n)}`` (numpy), what
    :func:`~torchdyn_arm.recordings.load_motion` reads."""
    g = np.random.default_rng(seed)
    tau, steps = _controller(tau, steps)
    lo, hi = (round(x / timestep) for x in interval)
    counts = g.integers(lo, hi + 1, steps)
    qs, taus = _mujoco_run(chain, tau, steps, timestep, counts, q0, qd0)
    q = qs + noise * g.standard_normal(qs.shape)
    if resolution is not None:
        q = resolution * np.round(q / resolution)
    t = np.concatenate([[0.0], np.cumsum(counts)]) * timestep
    qd = np.concatenate([np.zeros((1, q.shape[1])), np.diff(q, axis=0) / np.diff(t)[:, None]])
    return {"t": t, "q": q, "tau": np.concatenate([taus, taus[-1:]]), "qd": qd}


def pendulum_recording(torque_seed: int = 3, noise_seed: int = 1, noise: float = 1e-3, seconds: float = 6.0):
    """``(truth, motion)``: the kind of recording a user brings to the fit — MuJoCo (RK4 at 1 ms) running a damped
    double pendulum with off-axis COMs (1.3 and 0.6 kg, links 1 and 0.8 m), random torques of up to 2 N·m held
    0.1 s, angles at 100 Hz with ``noise`` rad of Gaussian noise."""
    from .fitting import hanging_chain

    truth = hanging_chain([1.0, 0.8], torch.tensor([1.3, 0.6]), torch.tensor([[0.03, -0.55], [-0.02, -0.38]]),
                          torch.tensor([0.09, 0.04]), damping=torch.tensor([0.06, 0.02])).double()
    tau = held_torques(round(seconds * 100), 2, hold=10, amplitude=2.0, seed=torque_seed)
    return truth, mujoco_motion(truth, tau, noise=noise, seed=noise_seed)


def whole_space(n: int, qd_max, samples: int = 20000, seed: int = 0):
    """States that cover the configuration space: ``q`` uniform in ``[-π, π]ⁿ``, ``q̇`` uniform in ``±qd_max``
    (``(n,)`` rad/s, e.g. the recorded range). Returns ``(q, qd)``, each ``(samples, n)`` float64."""
    g = torch.Generator().manual_seed(seed)
    u = lambda: 2 * torch.rand(samples, n, generator=g, dtype=torch.float64) - 1
    return torch.pi * u(), torch.as_tensor(qd_max, dtype=torch.float64) * u()


def tracking_controller(excitation, model, bandwidth: float = 10.0):
    """A controller for :func:`mujoco_motion` that follows an :class:`~torchdyn_arm.excitation.Excitation`:
    its feed-forward torque plus computed-torque PD on the tracking error,
    ``tau(k, q, qd) = τ_ff[k] + M(q) (ω² e + 2 ω ė)`` with ``M`` of the nominal ``model`` and ``ω = bandwidth``
    rad/s (critically damped; well below the sample rate, so the held torques stay stable)."""

    def tau(k, q, qd):
        e, ed = excitation.q[k] - q, excitation.qd[k] - qd
        M = model.mass_matrix(torch.as_tensor(q, dtype=torch.float64)).numpy()
        return excitation.tau[k] + M @ (bandwidth**2 * e + 2 * bandwidth * ed)

    return tau


def seven_joint_arm():
    """``(truth, nominal)``: a damped 7-joint arm (axes z-y-z-y-z-y-z, links of 0.08-0.3 m along z, 0.4-3 kg,
    COMs off the link axes, random inertias) and the guess a user would start from (masses 10-25 % off, COMs at
    the link midpoints, small isotropic inertias, uniform damping): M 7 % and G 84 % off over the workspace of
    :func:`arm_recording`."""
    f64 = lambda x: torch.tensor(x, dtype=torch.float64)
    z, y = [0, 0, 1], [0, 1, 0]
    ends = f64([[0, 0, 0.1], [0, 0, 0.3], [0, 0, 0.1], [0, 0, 0.3], [0, 0, 0.1], [0, 0, 0.2], [0, 0, 0.08]])

    def arm(mass, com, inertia, damping):
        return SpatialChain(axes=[z, y, z, y, z, y, z], a=com, b=ends - com, mass=mass, inertia=inertia,
                            damping=damping)

    off = 0.01 * torch.randn(7, 3, generator=torch.Generator().manual_seed(7), dtype=torch.float64)
    truth = arm(f64([3.0, 2.5, 2.0, 1.6, 1.2, 0.8, 0.4]), ends * f64([0.5, 0.6, 0.4, 0.55, 0.5, 0.45, 0.5])[:, None]
                + off, 0.05 * random_inertia(torch.Generator().manual_seed(3), 7),
                f64([0.1, 0.1, 0.08, 0.08, 0.05, 0.05, 0.03]))
    nominal = arm(f64([2.5, 2.8, 1.7, 1.8, 1.0, 0.9, 0.3]), ends * 0.5,
                  0.01 * torch.eye(3, dtype=torch.float64).expand(7, 3, 3), f64([0.05] * 7))
    return truth, nominal


def arm_recording(truth, nominal, seconds: float = 20.0, harmonics: int = 8, q_range=2.0, qd_max=4.0,
                  tau_max=40.0, noise: float = 1e-3, seed: int = 1):
    """What a user records to identify an arm: an excitation designed on the ``nominal`` model
    (:func:`~torchdyn_arm.excitation.design_excitation` with these limits) tracked by ``truth`` in MuJoCo
    (:func:`tracking_controller`), angles at 100 Hz with ``noise`` rad. Returns a
    :class:`~torchdyn_arm.recordings.Motion`."""
    from .excitation import design_excitation

    ex = design_excitation(nominal, seconds=seconds, harmonics=harmonics, qd_max=qd_max, q_range=q_range,
                           tau_max=tau_max)
    return mujoco_motion(truth, tracking_controller(ex, nominal), steps=len(ex.t) - 1, noise=noise, seed=seed,
                         q0=ex.q[0], qd0=ex.qd[0])


def workspace(motion, samples: int = 20000, seed: int = 0):
    """States over a recording's workspace: ``q`` uniform in the box of the recorded angles, ``q̇`` uniform within
    ± the largest recorded rates (finite differences). Returns ``(q, qd)``, each ``(samples, n)`` float64."""
    g = torch.Generator().manual_seed(seed)
    n = motion.q.shape[1]
    lo, hi = torch.as_tensor(motion.q.min(0)), torch.as_tensor(motion.q.max(0))
    qd_max = torch.as_tensor(np.abs(np.diff(motion.q, axis=0)).max(0) / motion.dt)
    u = lambda: torch.rand(samples, n, generator=g, dtype=torch.float64)
    return lo + (hi - lo) * u(), qd_max * (2 * u() - 1)
