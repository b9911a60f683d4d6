"""Export chains to the independent engines used as references in tests and benchmarks (MuJoCo, Pinocchio).

Both imports are lazy: ``mujoco`` and ``pin`` are optional (``pip install torchdyn_arm[dev]``).
A :class:`PlanarChain` is exported as the equivalent spatial chain in the x-y plane (hinges about +z).
"""

from __future__ import annotations

import numpy as np
import torch

from .chain import PlanarChain, SerialChain

__all__ = ["spatial_arrays", "to_mjcf", "to_pinocchio"]


def spatial_arrays(chain: SerialChain) -> dict:
    """The chain's parameters as float64 numpy arrays in spatial form (planar chains embedded in 3D)."""
    g = lambda t: t.detach().cpu().to(torch.float64).numpy()
    n = chain.num_dof
    joint = dict(damping=g(chain.damping), friction=g(chain.friction), friction_velocity=g(chain.friction_velocity),
                 armature=g(chain.armature), **{f"{k}_limit": g(t) for k, t in chain.limits._asdict().items()},
                 prismatic=np.array(chain.prismatic, dtype=bool))
    if isinstance(chain, PlanarChain):
        pad = lambda x: np.concatenate([x, np.zeros((*x.shape[:-1], 1))], axis=-1)
        J = g(chain.inertia)
        # only Izz matters for motion in the plane; Ixx = Iyy = Izz keeps MuJoCo's triangle inequality
        axes = np.where(joint["prismatic"][:, None], pad(g(chain.axes)), np.array([0.0, 0.0, 1.0]))
        return dict(axes=axes, a=pad(g(chain.a)), b=pad(g(chain.b)),
                    mass=g(chain.mass), inertia=J[:, None, None] * np.eye(3), gravity=pad(g(chain.gravity)),
                    base=pad(g(chain.base)), rotations=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)), **joint)
    return dict(axes=g(chain.axes), a=g(chain.a), b=g(chain.b), mass=g(chain.mass), inertia=g(chain.inertia),
                gravity=g(chain.gravity), base=g(chain.base), rotations=g(chain.rotations), **joint)


def _full_inertia(J) -> list:
    return [J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]]


_MJ_INTEGRATORS = ("Euler", "RK4", "implicit", "implicitfast")


def to_mjcf(chain, timestep: float = 0.01, integrator: str = "RK4") -> str:
    """An MJCF model of the chain: nested bodies ``link1``…, hinge (or, for a prismatic joint, slide) joints
    ``joint1``…, a unit-gear motor per joint (``ctrl`` = joint torque, N·m, or force, N), no geoms or contacts.

    The joint models become the joints' ``damping``, ``armature`` (the same model as this library's) and
    ``frictionloss`` (MuJoCo's dry friction is a constraint force that can hold a joint at rest; this library's
    Coulomb friction is the smooth ``f tanh(q̇ / v_s)``: the two agree for ``|q̇| ≫ v_s``); finite position limits
    become ``range`` (MuJoCo then enforces them), finite effort limits ``actuatorfrcrange``.

    Body ``link{i}`` has its frame at joint i with the chain's link-i orientation and its inertial at the COM.
    A :class:`~torchdyn_arm.RigidBody` or :class:`~torchdyn_arm.FloatingBaseChain` becomes a body ``base``
    with a free joint (MuJoCo's ``qpos = [r, Q (wxyz), θ]``, ``qvel = [v (world), ω (body), θ̇]``: the same
    coordinates as this library's) whose frame is the base COM; the arm's bodies are nested in it.
    """
    from ._batch import check_number
    from .chain import SerialChain
    from .floating import FloatingBaseChain, RigidBody

    timestep = check_number(timestep, "timestep (s)", minimum=0, strict=True)
    if integrator not in _MJ_INTEGRATORS:
        raise ValueError(f"integrator must be one of {_MJ_INTEGRATORS} (MuJoCo's), got {integrator!r}")
    if not isinstance(chain, (SerialChain, RigidBody, FloatingBaseChain)):
        raise ValueError(f"chain must be a PlanarChain, SpatialChain, RigidBody or FloatingBaseChain, "
                         f"got {type(chain).__name__}")
    fmt = lambda v: " ".join(f"{x:.17g}" for x in np.ravel(v))
    g = lambda t: t.detach().cpu().to(torch.float64).numpy()
    if isinstance(chain, (RigidBody, FloatingBaseChain)):
        base = chain if isinstance(chain, RigidBody) else chain.base
        arm = "" if isinstance(chain, RigidBody) else _mjcf_bodies(chain.arm, fmt, depth=1)
        n = chain.num_joints
        gravity = g(base.gravity)
        bodies = ('    <body name="base">\n      <freejoint name="root"/>\n'
                  f'      <inertial pos="0 0 0" mass="{float(base.mass):.17g}" '
                  f'fullinertia="{fmt(_full_inertia(g(base.inertia)))}"/>\n' + arm + "    </body>\n")
    else:
        n, gravity, bodies = chain.num_dof, spatial_arrays(chain)["gravity"], _mjcf_bodies(chain, fmt, depth=0)
    return (
        '<mujoco model="torchdyn_arm">\n'
        '  <compiler angle="radian"/>\n'
        f'  <option timestep="{timestep}" gravity="{fmt(gravity)}" integrator="{integrator}">\n'
        '    <flag contact="disable"/>\n  </option>\n'
        "  <worldbody>\n" + bodies + "  </worldbody>\n"
        + "  <actuator>\n"
        + "".join(f'    <motor joint="joint{i + 1}"/>\n' for i in range(n))
        + "  </actuator>\n"
        + "</mujoco>\n"
    )


def _mjcf_bodies(chain: SerialChain, fmt, depth: int) -> str:
    p = spatial_arrays(chain)
    body, close = [], []
    for i in range(chain.num_dof):
        pos = p["base"] if i == 0 else p["a"][i - 1] + p["b"][i - 1]
        full = _full_inertia(p["inertia"][i])
        ind = "  " * (i + 2 + depth)
        body.append(
            f'{ind}<body name="link{i + 1}" pos="{fmt(pos)}" quat="{fmt(p["rotations"][i])}">\n'
            f'{ind}  <joint name="joint{i + 1}" type="{"slide" if p["prismatic"][i] else "hinge"}" '
            f'axis="{fmt(p["axes"][i])}" '
            f'damping="{p["damping"][i]:.17g}" armature="{p["armature"][i]:.17g}" '
            f'frictionloss="{p["friction"][i]:.17g}"{_mjcf_limits(p, i)}/>\n'
            f'{ind}  <inertial pos="{fmt(p["a"][i])}" mass="{p["mass"][i]:.17g}" fullinertia="{fmt(full)}"/>'
        )
        close.append(f"{ind}</body>")
    return "\n".join(body) + "\n" + "\n".join(reversed(close)) + "\n"


def _mjcf_limits(p: dict, i: int) -> str:
    """The MJCF attributes of joint i's finite limits (position range, actuator force range)."""
    out = ""
    lo, hi = p["lower_limit"][i], p["upper_limit"][i]
    if np.isfinite(lo) or np.isfinite(hi):
        out += f' limited="true" range="{max(lo, -1e10):.17g} {min(hi, 1e10):.17g}"'
    effort = p["effort_limit"][i]
    if np.isfinite(effort):
        out += f' actuatorfrclimited="true" actuatorfrcrange="{-effort:.17g} {effort:.17g}"'
    return out


def to_pinocchio(chain: SerialChain):
    """A ``pinocchio.Model`` of the chain (joint i's frame = link i's frame; revolute about, or prismatic along,
    the chain's axes).

    The rotor inertia is ``model.armature``, the Coulomb friction and damping ``model.friction`` and
    ``model.damping``, the limits ``model.lowerPositionLimit`` … ``model.effortLimit``. Pinocchio's ABA/RNEA
    use the armature but ignore joint damping and friction: compare with those zero.
    """
    import pinocchio as pin

    from .quaternion import to_matrix

    p = spatial_arrays(chain)
    model = pin.Model()
    model.gravity.linear = p["gravity"]
    F = to_matrix(torch.as_tensor(p["rotations"])).numpy()
    parent = 0
    for i in range(chain.num_dof):
        pos = p["base"] if i == 0 else p["a"][i - 1] + p["b"][i - 1]
        kind = pin.JointModelPrismaticUnaligned if p["prismatic"][i] else pin.JointModelRevoluteUnaligned
        jid = model.addJoint(parent, kind(p["axes"][i]), pin.SE3(F[i], pos), f"joint{i + 1}")
        model.appendBodyToJoint(jid, pin.Inertia(float(p["mass"][i]), p["a"][i], p["inertia"][i]),
                                pin.SE3.Identity())
        parent = jid
    model.armature = p["armature"]
    model.friction, model.damping = p["friction"], p["damping"]
    model.lowerPositionLimit, model.upperPositionLimit = p["lower_limit"], p["upper_limit"]
    model.velocityLimit, model.effortLimit = p["velocity_limit"], p["effort_limit"]
    return model
