"""The small algebra the physics is written on: forward-mode dual numbers over batched tensors, vectors,
matrices and quaternions as tuples of scalars, and unrolled tiny solves.

Every scalar is a ``(B,)`` tensor (or a 0-d parameter, or a :class:`Dual` of them) and every vector a tuple of
scalars, so that the loops over links, joints and matrix entries are Python loops unrolled at trace time and
the traced graph is purely elementwise: one loop over the batch when compiled, plain tensor ops eagerly.
Nothing here knows about chains or time steps.
"""

from __future__ import annotations

import torch

__all__ = ["Dual", "sin", "cos", "sqrt", "recip", "tanh", "add", "sub", "scale", "dot", "cross", "perp", "matvec",
           "tmatvec", "matmul", "qmul", "qconj", "qrotate", "qexp", "solve", "max_of", "sum_of", "add_any",
           "entries", "tree", "seed", "stack_entries"]


# --------------------------------------------------------------------------------------------------------------
# forward-mode dual numbers over batched tensors


class Dual:
    """``v + Σ_j ε_j t_j``: a value ``v`` (a tensor of the batch shape, or 0-d for a parameter) and ``k``
    directional derivatives ``t`` (a tuple; an entry is a tensor, a Python number, or None for zero; ``t`` None:
    no tangents), with ``ε_i ε_j = 0``.

    Every scalar in the kernels is a Dual (plain values have ``t = None``), so the same code computes values
    alone or values with exact derivatives. Tangents are separate tensors of the batch shape, not a stacked
    ``(k, B)`` tensor, so that every op of the traced graph has the same iteration space and inductor fuses them
    into one loop (a stacked ``(1 + k, B)`` tensor would break it into several); zero entries (a joint's angle
    does not depend on the joints after it) are skipped at trace time.
    (Inside these methods a tensor is never the left operand of an operator with a Dual: dynamo cannot trace
    that reflected dispatch.)
    """

    __slots__ = ("v", "t")

    def __init__(self, v, t=None):
        self.v, self.t = v, t

    def __add__(self, o):
        if not isinstance(o, Dual):
            return Dual(self.v + o, self.t)
        return Dual(self.v + o.v, _tadd(self.t, o.t))

    __radd__ = __add__

    def __sub__(self, o):
        if not isinstance(o, Dual):
            return Dual(self.v - o, self.t)
        return Dual(self.v - o.v, _tadd(self.t, _tscale(o.t, -1.0)))

    def __rsub__(self, o):
        return Dual(o - self.v, _tscale(self.t, -1.0))

    def __neg__(self):
        return Dual(-self.v, _tscale(self.t, -1.0))

    def __mul__(self, o):
        if not isinstance(o, Dual):
            return Dual(self.v * o, _tscale(self.t, o))
        return Dual(self.v * o.v, _tadd(_tscale(self.t, o.v), _tscale(o.t, self.v)))

    __rmul__ = __mul__

    def __truediv__(self, o):
        if isinstance(o, Dual):
            raise TypeError("division by a Dual is not used by the kernels")
        return Dual(self.v / o, _tscale(self.t, 1.0 / o))

    def tangent(self, j: int):
        """The j-th directional derivative as a tensor of the value's shape."""
        x = None if self.t is None else self.t[j]
        if x is None:
            return torch.zeros_like(self.v)
        return x if isinstance(x, torch.Tensor) else torch.full_like(self.v, x)


def _tadd(a, b):
    if a is None:
        return b
    if b is None:
        return a
    return tuple(y if x is None else x if y is None else x + y for x, y in zip(a, b, strict=True))


def _tscale(a, s):
    if a is None:
        return None
    return tuple(None if x is None else x * s for x in a)


def sin(x):
    """sin of a :class:`Dual` (value and tangents)."""
    return Dual(torch.sin(x.v), _tscale(x.t, torch.cos(x.v)))


def cos(x):
    """cos of a :class:`Dual` (value and tangents)."""
    return Dual(torch.cos(x.v), _tscale(x.t, -torch.sin(x.v)))


# vectors, matrices and quaternions on tuples of scalars (tensors or Duals)


def add(a, b):
    """Sum of two tuple vectors of equal length."""
    return tuple(x + y for x, y in zip(a, b, strict=True))


def sub(a, b):
    """Difference ``a - b`` of two tuple vectors of equal length."""
    return tuple(x - y for x, y in zip(a, b, strict=True))


def scale(s, a):
    """A tuple vector times a scalar (number, tensor or :class:`Dual`)."""
    return tuple(s * x for x in a)


def dot(a, b):
    """Inner product of two tuple vectors of equal length."""
    out = a[0] * b[0]
    for x, y in zip(a[1:], b[1:], strict=True):
        out = out + x * y
    return out


def cross(a, b):
    """3D cross product; planar (2D) vectors give the scalar z component."""
    if len(a) == 2:
        return a[0] * b[1] - a[1] * b[0]
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def perp(a):
    """``e_z × a`` for planar vectors."""
    return (-a[1], a[0])


def matvec(R, x):
    """``R x`` for ``R`` a 3×3 tuple of rows."""
    return tuple(dot(row, x) for row in R)


def tmatvec(R, x):
    """``Rᵀ x``."""
    return tuple(R[0][c] * x[0] + R[1][c] * x[1] + R[2][c] * x[2] for c in range(3))


def matmul(A, B):
    """Product of two 3x3 tuple matrices (tuples of rows)."""
    return tuple(tuple(A[r][0] * B[0][c] + A[r][1] * B[1][c] + A[r][2] * B[2][c] for c in range(3)) for r in range(3))


def qmul(a, b):
    """Hamilton product of wxyz quaternions given as 4-tuples of scalars."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def solve(A, b):
    """``A⁻¹ b`` for a small ``A`` (list of rows of ``(B,)`` tensors) by Gaussian elimination unrolled for the
    static size, without pivoting: the systems here are mass matrices (SPD) and DEL Jacobians ``≈ -M/h``
    (definite for the step sizes the integrator converges at). A zero pivot gives a non-finite sample, which
    the caller flags and re-solves with the pivoting solver."""
    n = len(b)
    A = [list(r) for r in A]
    x = list(b)
    for k in range(n):
        inv = 1.0 / A[k][k]
        for i in range(k + 1, n):
            f = A[i][k] * inv
            for j in range(k + 1, n):
                A[i][j] = A[i][j] - f * A[k][j]
            x[i] = x[i] - f * x[k]
    out = [None] * n
    for i in reversed(range(n)):
        s = x[i]
        for j in range(i + 1, n):
            s = s - A[i][j] * out[j]
        out[i] = s / A[i][i]
    return out


def qconj(a):
    """Conjugate ``[w, -x, -y, -z]`` of a tuple quaternion."""
    return (a[0], -a[1], -a[2], -a[3])


def qrotate(Q, x):
    """``R(Q) x`` (``Q`` a unit quaternion as a 4-tuple)."""
    w, v = Q[0], Q[1:]
    t = scale(2.0, cross(v, x))
    return add(add(x, scale(w, t)), cross(v, t))


def sqrt(x: Dual) -> Dual:
    """Square root of a :class:`Dual` (value and tangents)."""
    y = torch.sqrt(x.v)
    return Dual(y, None if x.t is None else tuple(None if t is None else t * (0.5 / y) for t in x.t))


def recip(x):
    """``1 / x`` of a :class:`Dual` (value and tangents) or of a tensor."""
    if not isinstance(x, Dual):
        return 1.0 / x
    y = 1.0 / x.v
    return Dual(y, None if x.t is None else tuple(None if t is None else -t * (y * y) for t in x.t))


def tanh(x):
    """tanh of a :class:`Dual` (value and tangents) or of a tensor."""
    if not isinstance(x, Dual):
        return torch.tanh(x)
    y = torch.tanh(x.v)
    return Dual(y, _tscale(x.t, 1.0 - y * y))


def qexp(phi):
    """Unit quaternion of the rotation vector ``phi`` (3 tensors), as :func:`torchdyn_arm.quaternion.exp`."""
    theta2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
    small = theta2 < 1e-12
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    sinc = torch.where(small, 0.5 - theta2 / 48.0, torch.sin(0.5 * theta) / theta)
    cos = torch.where(small, 1.0 - theta2 / 8.0, torch.cos(0.5 * theta))
    return (cos, sinc * phi[0], sinc * phi[1], sinc * phi[2])


def add_any(x, y):
    """``x + y`` where either may be None (nothing yet); scalars or tuples."""
    if x is None:
        return y
    if y is None:
        return x
    return add(x, y) if isinstance(x, tuple) else x + y


def max_of(xs):
    """Elementwise maximum of a list of tensors (an unrolled reduction: no reduction kernel)."""
    out = xs[0]
    for x in xs[1:]:
        out = torch.maximum(out, x)
    return out


def sum_of(xs):
    """Sum of a list of tensors (unrolled)."""
    out = xs[0]
    for x in xs[1:]:
        out = out + x
    return out


def entries(x, d: int):
    """A column-layout ``(d, *batch)`` tensor as a tuple of its ``d`` rows, each a tangent-free :class:`Dual`
    (a tuple of Duals passes through: values already computed in the kernel, e.g. rotated wrench forces)."""
    if isinstance(x, tuple):
        return x
    return tuple(Dual(x[i]) for i in range(d))


def tree(t: torch.Tensor, dims: int, slots=None):
    """The leading ``dims`` dims of a parameter tensor as nested tuples of (0-d) Duals; with ``slots = (counter,
    k)`` each gets the next unit tangent of ``k`` (the adjoint's parameter directions)."""
    if dims == 0:
        if slots is None:
            return Dual(t)
        i = next(slots[0])
        return Dual(t, tuple(1.0 if j == i else None for j in range(slots[1])))
    return tuple(tree(t[i], dims - 1, slots) for i in range(t.shape[0]))


def seed(x, k: int):
    """Duals of ``x`` (n tensors) with unit tangents ``e_i`` in ``k = n`` slots."""
    return [Dual(xi, tuple(1.0 if j == i else None for j in range(k))) for i, xi in enumerate(x)]


def stack_entries(rows, zero=None):
    """Nested lists of ``(B,)`` tensors or Duals → one tensor ``(B, *shape)``, by one stack of all the
    entries: inductor then writes each entry straight into the output from the fused loop (nested stacks
    stored each inner stack and copied it, in a loop of its own: 16 loops instead of 1 for the 7-link FK).
    With ``zero`` (a ``(B,)`` tensor), entries of another shape — Python numbers, 0-d parameters (a constant
    screw entry, a sliding root's rotation), a tangent that only a seed fixes — are broadcast onto it."""
    leaves, shape = [], []

    def walk(x, depth):
        if isinstance(x, (list, tuple)):
            if len(shape) == depth:
                shape.append(len(x))
            for y in x:
                walk(y, depth + 1)
        else:
            x = x.v if isinstance(x, Dual) else x
            if zero is not None and not (isinstance(x, torch.Tensor) and x.shape == zero.shape):
                x = zero + x
            leaves.append(x)

    walk(rows, 0)
    if len({x.dim() for x in leaves}) > 1:  # entries only parameters fix (behind sliding joints) are 0-d
        leaves = torch.broadcast_tensors(*leaves)
    out = torch.stack(leaves, -1)
    return out.reshape(*out.shape[:-1], *shape)
