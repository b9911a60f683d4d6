"""The fits' optimizers: Levenberg–Marquardt on Gauss–Newton normal equations, dense (:class:`DenseNormal`) or in
a shooting stage's arrow structure (:class:`ShootingNormal`, the windows' start states eliminated), and L-BFGS
with gradients through the rollouts (:func:`lbfgs`)."""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["DenseNormal", "ShootingNormal", "levenberg_marquardt", "lbfgs"]


class DenseNormal:
    """The Gauss–Newton normal equations ``JᵀJ δ = -Jᵀr`` of a dense Jacobian ``J (N, P)``, with Marquardt's
    diagonal damping: :meth:`solve` gives the Levenberg–Marquardt step at ``λ``."""

    def __init__(self, J, r):
        self.A, self.g = J.t() @ J, J.t() @ r
        d = torch.diagonal(self.A)
        self.d = d.clamp_min(1e-12 * float(d.max()))

    def solve(self, lam: float):
        """The step at damping ``λ``: ``(JᵀJ + λ diag(JᵀJ)) δ = −Jᵀr``."""
        return torch.linalg.solve(self.A + lam * torch.diag(self.d), -self.g)


class ShootingNormal:
    """The normal equations of a shooting stage, kept in their arrow structure: the model's block ``A_mm``
    ``(pm, pm)``, each window's coupling ``A_ms (W, pm, 2n)`` and start-state block ``A_ss (W, 2n, 2n)``.
    :meth:`solve` eliminates the start states (the Schur complement, as in bundle adjustment): O(W (pm² n))
    instead of the dense system's O((pm + 2 W n)³), and nothing of size (W n)² is formed (a 7-link arm's 190
    windows would make it 2700 × 2700)."""

    def __init__(self, Jm, Js, r):
        self.Amm = torch.einsum("wrp,wrq->pq", Jm, Jm)
        self.Ams = torch.einsum("wrp,wrs->wps", Jm, Js)
        self.Ass = torch.einsum("wrs,wrt->wst", Js, Js)
        self.gm, self.gs = torch.einsum("wrp,wr->p", Jm, r), torch.einsum("wrs,wr->ws", Js, r)
        dm, ds = torch.diagonal(self.Amm), torch.diagonal(self.Ass, dim1=-2, dim2=-1)
        floor = 1e-12 * float(torch.maximum(dm.max(), ds.max()))
        self.dm, self.ds = dm.clamp_min(floor), ds.clamp_min(floor)

    def solve(self, lam: float):
        """The step ``[δθ_m, δq̇_0 (W n), δq_0 (W n)]`` at damping ``λ``."""
        pm, n = self.Amm.shape[0], self.Ass.shape[-1] // 2
        S = self.Ass + lam * torch.diag_embed(self.ds)
        X = torch.linalg.solve(S, torch.cat([self.Ams.transpose(1, 2), self.gs[..., None]], -1))  # (W, 2n, pm+1)
        Sm = self.Amm + lam * torch.diag(self.dm) - torch.einsum("wps,wsq->pq", self.Ams, X[..., :pm])
        dm = torch.linalg.solve(Sm, -self.gm + torch.einsum("wps,ws->p", self.Ams, X[..., pm]))
        ds = -(X[..., pm] + torch.einsum("wsp,p->ws", X[..., :pm], dm))
        return torch.cat([dm, ds[:, :n].reshape(-1), ds[:, n:].reshape(-1)])

    def model_covariance(self):
        """``[(JᵀJ)⁻¹]_mm``, the model block of the inverse: the inverse of the Schur complement (pseudo-inverse
        in the diagonal scaling, so an unexcited direction gets no variance instead of overflowing)."""
        X = torch.linalg.solve(self.Ass, self.Ams.transpose(1, 2))
        Sm = self.Amm - torch.einsum("wps,wsq->pq", self.Ams, X)
        d = torch.diagonal(Sm).clamp_min(1e-300).sqrt()
        D = d[:, None] * d[None, :]
        return torch.linalg.pinv(Sm / D, rtol=1e-10, hermitian=True) / D


def levenberg_marquardt(theta, residual, normal, iters: int, lam: float = 1e-3, say=None):
    """Minimize ``|r(θ)|²`` by Levenberg–Marquardt (Marquardt's diagonal scaling) for at most ``iters``
    iterations; ``normal(θ, r)`` gives the
    Gauss–Newton system (:class:`DenseNormal`, :class:`ShootingNormal`); returns ``(θ, mean r²)``. A trial
    step whose residual is not finite, or at which ``residual`` raises ``ValueError`` (parameters so far out
    that they overflow: no chain to simulate), is rejected like one that raises the loss. ``say``: a progress
    printer, called after every iteration."""
    r = residual(theta)
    loss = float(r @ r)
    for it in range(iters):
        system = normal(theta, r)
        while lam < 1e12:
            step = system.solve(lam)
            try:
                r_new = residual(theta + step)
                new = float(r_new @ r_new)
            except ValueError:
                new = float("nan")
            if new < loss:  # NaN compares False: a diverged trial is rejected
                break
            lam *= 4.0
        else:
            break
        # a looser test (the sum of squares falling by < 0.01 of the noise variance) stopped the 7-joint arm's
        # first stage at a damped, slow stretch 2.5 % above its optimum: only a loss that stopped changing
        theta, r, done = theta + step, r_new, (loss - new) <= 1e-10 * loss
        loss, lam = new, max(lam / 3.0, 1e-12)
        if say is not None:
            say(f"    iteration {it + 1}: loss {loss / r.numel():.4e} rad², λ {lam:.1e}")
        if done:
            break
    return theta, loss / r.numel()


def lbfgs(theta, residual, iters: int, free: int):
    """``iters`` strong-Wolfe L-BFGS iterations on ``mean r(θ)²`` over the first ``free`` entries of ``θ`` (the
    rest held), with implicit gradients through the rollouts; returns ``(θ, mean r²)``. The loss sits at the
    noise floor (~1e-6 rad²): the default tolerances (1e-9 change) would stop it at once."""
    x, rest = nn.Parameter(theta[:free].clone()), theta[free:]
    loss_fn = lambda: (residual(torch.cat([x, rest])) ** 2).mean()
    lb = torch.optim.LBFGS([x], lr=1.0, max_iter=iters, history_size=20, line_search_fn="strong_wolfe",
                           tolerance_grad=1e-14, tolerance_change=1e-16)

    def closure():
        lb.zero_grad()
        loss = loss_fn()
        loss.backward()
        return loss

    lb.step(closure)
    with torch.no_grad():
        return torch.cat([x.detach(), rest]), loss_fn().item()
