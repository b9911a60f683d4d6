"""Unit-quaternion calculus, batched over any leading dims.

Convention (DESIGN.md §2): ``Q = [s, v] = [w, x, y, z]``, scalar first, Hamilton product, shape ``(..., 4)``.
``Q`` maps body to world, ``x_world = Q * [0; x_body] * Q†``.

- ``lmult(Q) = L(Q) = [[s, -vᵀ], [v, s I + v̂]]`` and ``rmult(Q) = R(Q) = [[s, -vᵀ], [v, s I - v̂]]``, so that
  ``Q1 * Q2 = L(Q1) Q2 = R(Q2) Q1``;
- ``H = [0; I₃]`` (4×3), ``T = diag(1, -1, -1, -1)``, ``to_matrix(Q) = Hᵀ L(Q) R(Q)ᵀ H``;
- ``attitude_jacobian(Q) = G(Q) = L(Q) H`` (4×3), with ``Q̇ = ½ G(Q) ω`` for ``ω`` in the body frame;
- ``exp(φ)`` is the rotation by the rotation vector ``φ`` (angle ``|φ|`` rad about ``φ/|φ|``), so
  ``Q * exp(φ) ≈ Q + ½ G(Q) φ`` and ``log`` is its inverse (angle in ``[0, π]``).

Every map is differentiable and NaN-free (values and gradients) at zero rotation and at 180°.
"""

from __future__ import annotations

import torch

from ._batch import check_finite, check_last_dim
from .algebra import qmul

__all__ = [
    "multiply",
    "conjugate",
    "lmult",
    "rmult",
    "H",
    "T",
    "attitude_jacobian",
    "to_matrix",
    "from_matrix",
    "exp",
    "log",
    "rotate",
    "normalize",
    "identity",
    "hat",
    "wxyz_to_xyzw",
    "xyzw_to_wxyz",
]

# Below this angle (rad) the Taylor branches of the exp/log maps are used; their error is O(θ⁴) ≈ 1e-16.
_SMALL_ANGLE = 1e-4


def hat(v: torch.Tensor) -> torch.Tensor:
    """Skew-symmetric cross-product matrix: ``hat(v) @ x = v × x``. ``(..., 3) -> (..., 3, 3)``."""
    check_last_dim(v, 3, "v")
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(*v.shape[:-1], 3, 3)


def multiply(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``q1 * q2``. ``(..., 4), (..., 4) -> (..., 4)`` (broadcasting).

    Example:
        >>> i, j = torch.tensor([0.0, 1.0, 0.0, 0.0]), torch.tensor([0.0, 0.0, 1.0, 0.0])
        >>> multiply(i, j).tolist()  # i j = k
        [0.0, 0.0, 0.0, 1.0]
    """
    check_last_dim(q1, 4, "q1")
    check_last_dim(q2, 4, "q2")
    return torch.stack(qmul(q1.unbind(-1), q2.unbind(-1)), dim=-1)


def conjugate(q: torch.Tensor) -> torch.Tensor:
    """``Q† = [s, -v] = T Q``. ``(..., 4) -> (..., 4)``."""
    check_last_dim(q, 4, "q")
    return torch.cat([q[..., :1], -q[..., 1:]], dim=-1)


def lmult(q: torch.Tensor) -> torch.Tensor:
    """Left-multiplication matrix ``L(Q)``, ``Q * P = L(Q) P``. ``(..., 4) -> (..., 4, 4)``."""
    check_last_dim(q, 4, "q")
    s, v = q[..., :1], q[..., 1:]
    eye = torch.eye(3, dtype=q.dtype, device=q.device)
    top = torch.cat([s, -v], dim=-1).unsqueeze(-2)
    bottom = torch.cat([v.unsqueeze(-1), s.unsqueeze(-1) * eye + hat(v)], dim=-1)
    return torch.cat([top, bottom], dim=-2)


def rmult(q: torch.Tensor) -> torch.Tensor:
    """Right-multiplication matrix ``R(Q)``, ``P * Q = R(Q) P``. ``(..., 4) -> (..., 4, 4)``."""
    check_last_dim(q, 4, "q")
    s, v = q[..., :1], q[..., 1:]
    eye = torch.eye(3, dtype=q.dtype, device=q.device)
    top = torch.cat([s, -v], dim=-1).unsqueeze(-2)
    bottom = torch.cat([v.unsqueeze(-1), s.unsqueeze(-1) * eye - hat(v)], dim=-1)
    return torch.cat([top, bottom], dim=-2)


def H(dtype: torch.dtype | None = None, device=None) -> torch.Tensor:
    """``H = [0; I₃]`` (4×3): embeds a 3-vector as a pure quaternion, ``[0; x] = H x``."""
    return torch.cat([torch.zeros(1, 3, dtype=dtype, device=device), torch.eye(3, dtype=dtype, device=device)])


def T(dtype: torch.dtype | None = None, device=None) -> torch.Tensor:
    """``T = diag(1, -1, -1, -1)`` (4×4): ``T Q = Q†``."""
    return torch.diag(torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=dtype, device=device))


def attitude_jacobian(q: torch.Tensor) -> torch.Tensor:
    """Attitude Jacobian ``G(Q) = L(Q) H``. ``(..., 4) -> (..., 4, 3)``.

    ``Q̇ = ½ G(Q) ω`` (ω in the body frame); for ``f(Q)``, ``∂f/∂φ = ∂f/∂Q · G(Q)`` with ``Q * [1; φ]``.
    """
    check_last_dim(q, 4, "q")
    s, v = q[..., :1], q[..., 1:]
    eye = torch.eye(3, dtype=q.dtype, device=q.device)
    return torch.cat([-v.unsqueeze(-2), s.unsqueeze(-1) * eye + hat(v)], dim=-2)


def to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrix ``Hᵀ L(Q) R(Q)ᵀ H`` (body → world) of a unit quaternion. ``(..., 4) -> (..., 3, 3)``."""
    check_last_dim(q, 4, "q")
    w, x, y, z = q.unbind(-1)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    return torch.stack(
        [
            1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
            2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
            2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)  # fmt: skip


def from_matrix(m: torch.Tensor) -> torch.Tensor:
    """Unit quaternion (w ≥ 0 up to the chosen branch) of a rotation matrix. ``(..., 3, 3) -> (..., 4)``.

    Shepperd's method: of the four algebraically equal formulas, the one with the largest denominator is
    used, so the result is accurate and differentiable everywhere, 180° rotations included.
    """
    if m.dim() < 2 or m.shape[-2:] != (3, 3):
        raise ValueError(f"m must have shape (..., 3, 3), got {tuple(m.shape)}")
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # 4 * (w², x², y², z²); clamped so that unselected branches never produce NaN gradients
    d = torch.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], dim=-1
    )
    r = torch.sqrt(d.clamp_min(1e-12))  # 2|w|, 2|x|, 2|y|, 2|z|
    cands = torch.stack(
        [
            torch.stack([r[..., 0], (m21 - m12) / r[..., 0], (m02 - m20) / r[..., 0], (m10 - m01) / r[..., 0]], -1),
            torch.stack([(m21 - m12) / r[..., 1], r[..., 1], (m01 + m10) / r[..., 1], (m02 + m20) / r[..., 1]], -1),
            torch.stack([(m02 - m20) / r[..., 2], (m01 + m10) / r[..., 2], r[..., 2], (m12 + m21) / r[..., 2]], -1),
            torch.stack([(m10 - m01) / r[..., 3], (m02 + m20) / r[..., 3], (m12 + m21) / r[..., 3], r[..., 3]], -1),
        ],
        dim=-2,
    ) * 0.5
    idx = d.argmax(dim=-1, keepdim=True).unsqueeze(-1).expand(*d.shape[:-1], 1, 4)
    q = torch.gather(cands, -2, idx).squeeze(-2)
    return q * torch.where(q[..., :1] < 0, -1.0, 1.0).to(q.dtype)


def exp(phi: torch.Tensor) -> torch.Tensor:
    """Unit quaternion of the rotation vector ``φ`` (rad). ``(..., 3) -> (..., 4)``."""
    check_last_dim(phi, 3, "phi")
    theta2 = (phi * phi).sum(-1, keepdim=True)
    small = theta2 < _SMALL_ANGLE**2
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    half = 0.5 * theta
    # sin(θ/2)/θ and cos(θ/2), Taylor-expanded near 0 so that the gradient stays finite
    sinc = torch.where(small, 0.5 - theta2 / 48.0, torch.sin(half) / theta)
    cos = torch.where(small, 1.0 - theta2 / 8.0, torch.cos(half))
    return torch.cat([cos, sinc * phi], dim=-1)


def log(q: torch.Tensor) -> torch.Tensor:
    """Rotation vector (rad, angle in ``[0, π]``) of a unit quaternion; inverse of :func:`exp`.

    ``Q`` and ``-Q`` give the same result. ``(..., 4) -> (..., 3)``. A zero (or non-finite) quaternion has
    no rotation: ``ValueError``.
    """
    check_last_dim(q, 4, "q")
    check_finite(q, "q")
    if not torch.compiler.is_compiling():
        zero = (q.detach() == 0).all(-1)
        if bool(zero.any()):
            idx = zero.nonzero()[0].tolist()
            raise ValueError(f"q must be a unit quaternion (w, x, y, z), got a zero quaternion at batch index {idx}")
    q = q * torch.where(q[..., :1] < 0, -1.0, 1.0).to(q.dtype)
    w, v = q[..., :1], q[..., 1:]
    s2 = (v * v).sum(-1, keepdim=True)
    small = s2 < _SMALL_ANGLE**2
    s = torch.sqrt(torch.where(small, torch.ones_like(s2), s2))
    # angle/|v| = 2 atan2(|v|, w)/|v|; near zero rotation 2/w (1 - |v|²/(3w²)) with w ≈ 1
    w_safe = torch.where(small, w, torch.ones_like(w))
    scale = torch.where(small, 2.0 / w_safe * (1.0 - s2 / (3.0 * w_safe**2)), 2.0 * torch.atan2(s, w) / s)
    return scale * v


def rotate(q: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Rotate body-frame vectors to the world frame: ``Q * [0; x] * Q†``. ``(..., 4), (..., 3) -> (..., 3)``."""
    check_last_dim(q, 4, "q")
    check_last_dim(x, 3, "x")
    v, x = torch.broadcast_tensors(q[..., 1:], x)
    t = 2.0 * torch.linalg.cross(v, x)
    return x + q[..., :1] * t + torch.linalg.cross(v, t)


def normalize(q: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """``Q / |Q|``. ``(..., 4) -> (..., 4)``. Raises ``ValueError`` on a (near-)zero quaternion."""
    check_last_dim(q, 4, "q")
    n = torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    if not bool((n.detach() >= eps).all()):  # written so that a NaN norm fails too
        raise ValueError("q must be finite and non-zero to normalize, got a quaternion of norm < 1e-12 or NaN")
    return q / n


def identity(*batch: int, dtype: torch.dtype | None = None, device=None) -> torch.Tensor:
    """Identity quaternion(s) ``[1, 0, 0, 0]`` of shape ``(*batch, 4)``."""
    q = torch.zeros(*batch, 4, dtype=dtype, device=device)
    q[..., 0] = 1.0
    return q


def wxyz_to_xyzw(q: torch.Tensor) -> torch.Tensor:
    """Reorder scalar-first ``[w, x, y, z]`` to the scalar-last ``[x, y, z, w]`` of Pinocchio/SciPy/roma."""
    check_last_dim(q, 4, "q")
    return torch.cat([q[..., 1:], q[..., :1]], dim=-1)


def xyzw_to_wxyz(q: torch.Tensor) -> torch.Tensor:
    """Reorder scalar-last ``[x, y, z, w]`` (Pinocchio/SciPy/roma) to this library's ``[w, x, y, z]``."""
    check_last_dim(q, 4, "q")
    return torch.cat([q[..., 3:], q[..., :3]], dim=-1)
