"""URDF import (through pytorch-kinematics' URDF parser) and export of spatial chains."""

from __future__ import annotations

import os

import numpy as np
import torch

__all__ = ["chain_arguments_from_urdf", "to_urdf", "urdf_source"]


def _rpy_matrix(rpy) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    # URDF: R = Rz(yaw) Ry(pitch) Rx(roll)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def _origin(obj) -> np.ndarray:
    """4×4 transform of a URDF ``<origin>`` (identity if absent)."""
    T = np.eye(4)
    o = getattr(obj, "origin", None)
    if o is not None:
        T[:3, :3] = _rpy_matrix(o.rpy if o.rpy is not None else (0, 0, 0))
        T[:3, 3] = o.xyz if o.xyz is not None else (0, 0, 0)
    return T


def _inertial(link):
    """(mass, COM in the link frame, inertia about the COM in the link frame) of a URDF link."""
    ine = link.inertial
    if ine is None or ine.mass is None or ine.mass == 0:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    T = _origin(ine)
    i = ine.inertia
    J = np.array([[i.ixx, i.ixy, i.ixz], [i.ixy, i.iyy, i.iyz], [i.ixz, i.iyz, i.izz]], dtype=float)
    return float(ine.mass), T[:3, 3].copy(), T[:3, :3] @ J @ T[:3, :3].T


def _combine(bodies):
    """Total mass, COM and inertia about it of rigid bodies [(m, c, J)] given in one frame (parallel axes)."""
    m = sum(b[0] for b in bodies)
    if m <= 0:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    c = sum(b[0] * b[1] for b in bodies) / m
    J = np.zeros((3, 3))
    for mi, ci, Ji in bodies:
        d = ci - c
        J += Ji + mi * (d @ d * np.eye(3) - np.outer(d, d))
    return m, c, J


def _quat_from_rot(R: np.ndarray) -> np.ndarray:
    from .quaternion import from_matrix

    return from_matrix(torch.as_tensor(R, dtype=torch.float64)).numpy()


def urdf_source(urdf) -> str:
    """How errors name a URDF: its path, or ``urdf (XML string)``."""
    return "urdf (XML string)" if str(urdf).lstrip().startswith("<") else str(urdf)


def chain_arguments_from_urdf(urdf: str, end_link: str | None = None, root_link: str | None = None) -> dict:
    """Constructor arguments of :class:`SpatialChain` for the serial path ``root_link → end_link`` of a URDF.

    Raises ``ValueError`` for a missing link, a branching path without ``end_link``, an unsupported joint type
    (floating, planar) or a movable link without mass.
    """
    from pytorch_kinematics.urdf_parser_py.urdf import URDF

    if not isinstance(urdf, (str, os.PathLike)):
        raise ValueError(f"urdf must be a URDF XML string or a path, got {type(urdf).__name__}")
    text, src = urdf, urdf_source(urdf)
    if not str(urdf).lstrip().startswith("<"):
        if not os.path.exists(urdf):
            raise ValueError(f"urdf must be a URDF XML string or an existing path, got {src!r}")
        if not os.path.isfile(urdf):
            raise ValueError(f"{src}: not a file (urdf must be a URDF XML string or a file path)")
        try:
            with open(urdf, encoding="utf-8") as fh:
                text = fh.read()
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"{src}: cannot be read as a URDF file ({exc})") from None
    try:
        robot = URDF.from_xml_string(text)
    except Exception as exc:  # noqa: BLE001 — lxml and the parser raise many types; all mean "not valid URDF"
        raise ValueError(f"{src}: not a valid URDF ({type(exc).__name__}: {exc})") from None
    try:
        return _chain_arguments(robot, end_link, root_link)
    except ValueError as exc:
        raise ValueError(f"{src}: {exc}") from None


def _chain_arguments(robot, end_link, root_link) -> dict:
    links = {lk.name: lk for lk in robot.links}
    parents: dict[str, str] = {}
    for j in robot.joints:  # a link with two parent joints closes a kinematic loop (URDF describes trees)
        if j.child in parents:
            raise ValueError(f"link {j.child!r} is the child of joints {parents[j.child]!r} and {j.name!r}: "
                             "a kinematic cycle (URDF must describe a tree)")
        parents[j.child] = j.name
    roots = [name for name in links if name not in parents]
    if not roots and links:
        raise ValueError("every link has a parent joint: a kinematic cycle (URDF must describe a tree)")
    children: dict[str, list] = {}
    for j in robot.joints:
        if j.parent not in links or j.child not in links:
            missing = j.parent if j.parent not in links else j.child
            raise ValueError(f"urdf joint {j.name!r} refers to link {missing!r}, which the URDF does not define")
        children.setdefault(j.parent, []).append(j)
    if root_link is None and len(roots) != 1:
        raise ValueError(f"root_link must be given: the URDF has {len(roots)} root links {sorted(roots)}")
    root = root_link or roots[0]
    if root not in links:
        raise ValueError(f"root_link must be a link of the URDF ({sorted(links)}), got {root!r}")
    if end_link is not None and end_link not in links:
        raise ValueError(f"end_link must be a link of the URDF ({sorted(links)}), got {end_link!r}")

    # the joint path root -> end_link
    parent_joint = {j.child: j for j in robot.joints}
    if end_link is None:
        leaves, stack = [], [root]
        while stack:
            name = stack.pop()
            kids = children.get(name, [])
            if not kids:
                leaves.append(name)
            stack.extend(j.child for j in kids)
        if len(leaves) != 1:
            raise ValueError(f"end_link must be given for a branching URDF; leaves are {sorted(leaves)}")
        end_link = leaves[0]
    path, name = [], end_link
    while name != root:
        if name not in parent_joint or len(path) > len(links):  # the second: a loop of parent joints
            if name in parent_joint:
                raise ValueError(f"the joints above {end_link!r} form a kinematic cycle (URDF must describe a tree)")
            raise ValueError(f"end_link {end_link!r} is not below root_link {root!r}")
        path.append(parent_joint[name])
        name = parent_joint[name].parent
    path.reverse()

    on_path = {j.name for j in path}
    axes, rots, a, b, mass, inertia, damping, friction, types = [], [], [], [], [], [], [], [], []
    limits = {"lower": [], "upper": [], "velocity": [], "effort": []}
    base = np.zeros(3)
    T_off = np.eye(4)  # current URDF link frame expressed in the current movable link's frame
    current = None  # index of the current movable link (None: still on the fixed base)
    com_prev = np.zeros(3)
    bodies: list = []

    def merge_subtree(link_name, T):
        """Inertial of link_name and of fixed-joint children off the path, in the movable frame."""
        m, c, J = _inertial(links[link_name])
        if m > 0:
            bodies.append((m, T[:3, :3] @ c + T[:3, 3], T[:3, :3] @ J @ T[:3, :3].T))
        for j in children.get(link_name, []):
            if j.name in on_path:
                continue
            if j.type == "fixed":
                merge_subtree(j.child, T @ _origin(j))
            # movable side branches off the path are not part of this serial chain: dropped

    def close_link():
        m, c, J = _combine(bodies)
        if m <= 0:
            raise ValueError(f"urdf link chain segment {len(mass)} has no mass; a movable link needs <inertial>")
        mass.append(m)
        a.append(c)
        inertia.append(J)
        return c

    for j in path:
        if j.type not in ("revolute", "continuous", "prismatic", "fixed"):
            raise ValueError(
                f"urdf joint {j.name!r} has type {j.type!r}; supported: revolute, continuous, prismatic, fixed"
            )
        if current is not None:
            merge_subtree(j.parent, T_off)
        T_joint = T_off @ _origin(j)
        if j.type == "fixed":
            T_off = T_joint
            continue
        if current is None:
            base = T_joint[:3, 3].copy()  # the URDF root frame is the world frame
        else:
            com_prev = close_link()
            b.append(T_joint[:3, 3] - com_prev)
        rots.append(_quat_from_rot(T_joint[:3, :3]))
        axis = np.array(j.axis if j.axis is not None else (1.0, 0.0, 0.0), dtype=float)
        axes.append(axis)
        types.append("prismatic" if j.type == "prismatic" else "revolute")
        damping.append(float(j.dynamics.damping) if j.dynamics is not None and j.dynamics.damping else 0.0)
        friction.append(float(j.dynamics.friction) if j.dynamics is not None and j.dynamics.friction else 0.0)
        for k, v in _limits(j).items():
            limits[k].append(v)
        current = len(axes) - 1
        bodies = []
        T_off = np.eye(4)
    if current is None:
        raise ValueError(f"urdf path {root!r} -> {end_link!r} has no revolute, continuous or prismatic joint")
    merge_subtree(path[-1].child, T_off)
    com_prev = close_link()
    b.append(T_off[:3, 3] - com_prev)  # the tip: origin of end_link

    f = lambda x: torch.as_tensor(np.array(x), dtype=torch.float64)
    return dict(axes=f(axes), a=f(a), b=f(b), mass=f(mass), inertia=f(inertia), base=f(base),
                rotations=f(rots), damping=f(damping), friction=f(friction),
                limits={k: f(v) for k, v in limits.items()}, joint_types=tuple(types))


def _limits(joint) -> dict:
    """A URDF joint's ``<limit>`` as :class:`~torchdyn_arm.JointLimits` fields: position limits of a revolute or
    prismatic joint (a continuous joint has none), effort and velocity where positive (URDF writes 0 for "none"
    too)."""
    inf = float("inf")
    lim = joint.limit
    out = {"lower": -inf, "upper": inf, "velocity": inf, "effort": inf}
    if lim is None:
        return out
    bounded = lim.lower is not None and lim.upper is not None and float(lim.lower) != float(lim.upper)
    if joint.type in ("revolute", "prismatic") and bounded:  # lower = upper (the parser's 0, 0): none given
        out["lower"], out["upper"] = float(lim.lower), float(lim.upper)
    for k in ("velocity", "effort"):
        v = getattr(lim, k)
        if v is not None and float(v) > 0:
            out[k] = float(v)
    return out


def to_urdf(chain, name: str = "torchdyn_arm_chain") -> str:
    """A URDF string of a :class:`SpatialChain` or :class:`PlanarChain` (links ``link0`` (base) … ``link{n}``,
    joints ``joint1`` …).

    Joint frames coincide with the chain's link frames (origin at joint i), so a URDF tool's frame of
    ``link{i}`` is the chain's link i frame at ``joint_positions(q)[..., i-1, :]``. A planar chain is written
    as its embedding in the x-y plane (hinges about +z, ``Ixx = Iyy = Izz``). URDF has no gravity: the
    chain's ``gravity`` is not written (``SpatialChain.from_urdf`` assumes ``(0, 0, -9.81)``).
    """
    from .chain import SerialChain
    from .export import spatial_arrays
    from .quaternion import to_matrix

    if not isinstance(chain, SerialChain):
        raise ValueError(f"chain must be a PlanarChain or SpatialChain (a fixed-base serial chain), got "
                         f"{type(chain).__name__}")
    n = chain.num_dof
    arr = spatial_arrays(chain)
    axes, a, b, m, J, base, damping, friction = (arr[k] for k in ("axes", "a", "b", "mass", "inertia", "base",
                                                                   "damping", "friction"))
    F = to_matrix(torch.as_tensor(arr["rotations"])).numpy()

    def rpy(R):
        # inverse of _rpy_matrix (ZYX)
        pitch = np.arcsin(-np.clip(R[2, 0], -1, 1))
        if abs(np.cos(pitch)) > 1e-9:
            roll, yaw = np.arctan2(R[2, 1], R[2, 2]), np.arctan2(R[1, 0], R[0, 0])
        else:
            roll, yaw = np.arctan2(-R[1, 2], R[1, 1]), 0.0
        return roll, pitch, yaw

    fmt = lambda v: " ".join(f"{x:.17g}" for x in v)
    lines = [f'<robot name="{name}">', '  <link name="link0"/>']
    for i in range(n):
        J_ = J[i]
        lines += [
            f'  <link name="link{i + 1}">',
            "    <inertial>",
            f'      <origin xyz="{fmt(a[i])}" rpy="0 0 0"/>',
            f'      <mass value="{m[i]:.17g}"/>',
            f'      <inertia ixx="{J_[0, 0]:.17g}" ixy="{J_[0, 1]:.17g}" ixz="{J_[0, 2]:.17g}" '
            f'iyy="{J_[1, 1]:.17g}" iyz="{J_[1, 2]:.17g}" izz="{J_[2, 2]:.17g}"/>',
            "    </inertial>",
            "  </link>",
        ]
        xyz = base if i == 0 else a[i - 1] + b[i - 1]
        lo, hi, vel, eff = (arr[f"{k}_limit"][i] for k in ("lower", "upper", "velocity", "effort"))
        bounded = bool(np.isfinite(lo) and np.isfinite(hi))
        limit = {k: f"{v:.17g}" for k, v in (("lower", lo), ("upper", hi)) if bounded}
        limit.update({k: f"{v:.17g}" for k, v in (("effort", eff), ("velocity", vel)) if np.isfinite(v)})
        slides = bool(arr["prismatic"][i])
        kind = "prismatic" if slides else "revolute" if bounded else "continuous"
        if limit or slides:  # URDF requires both effort and velocity in a <limit>; 0 reads back as none
            limit.setdefault("effort", "0")
            limit.setdefault("velocity", "0")
        lines += [
            f'  <joint name="joint{i + 1}" type="{kind}">',
            f'    <parent link="link{i}"/>',
            f'    <child link="link{i + 1}"/>',
            f'    <origin xyz="{fmt(xyz)}" rpy="{fmt(rpy(F[i]))}"/>',
            f'    <axis xyz="{fmt(axes[i])}"/>',
            f'    <dynamics damping="{damping[i]:.17g}" friction="{friction[i]:.17g}"/>',
            *([f'    <limit {" ".join(f"{k}={chr(34)}{v}{chr(34)}" for k, v in limit.items())}/>'] if limit or slides
              else []),
            "  </joint>",
        ]
    lines += ['  <link name="tip"/>',
              f'  <joint name="tip_joint" type="fixed"><parent link="link{n}"/><child link="tip"/>'
              f'<origin xyz="{fmt(a[n - 1] + b[n - 1])}" rpy="0 0 0"/></joint>', "</robot>"]
    return "\n".join(lines)
