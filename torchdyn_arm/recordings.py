"""Recorded motion: reading robot logs (``.npz`` or CSV), putting jittered timestamps on a uniform grid, and the
noise level of the recorded angles.

A recording is ``t (T,)`` s, joint angles ``q (T, n)`` rad, the torques ``tau (T, n)`` N·m, each held from its
sample to the next (what a controller running at the log's rate applies), and optionally measured velocities
``qd (T, n)`` rad/s. Real loggers do not sample uniformly (500 Hz loggers with intervals of 2–8 ms are common);
the fit's rollouts step at one step size, so :func:`load_motion` puts such a log on a uniform grid
(:func:`resample`): angles and velocities by cubic (four-point Lagrange) interpolation between the recorded
samples, whose error ``~ Δt⁴ q⁗ / 24`` stays far below encoder noise at logging rates; torques as the time average
of the recorded held torque over each grid interval, so that every grid interval applies the impulse the robot
received. A gap longer than ``max_gap`` (default five median intervals) is refused, naming the file and the time:
interpolating across it would invent motion (split the log there: several recordings fit together).

CSV files have a header row naming the columns ``t``, ``q1 … qn``, ``tau1 … taun`` and optionally ``qd1 … qdn``
(any order, other columns ignored), one sample per row, comma-separated.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._batch import check_number

__all__ = ["Motion", "load_motion", "load_motions", "resample", "save_motion", "noise_level", "MAX_GAP_INTERVALS"]

#: the default gap limit, in median sample intervals
MAX_GAP_INTERVALS = 5.0


@dataclass
class Motion:
    """Recorded motion on a uniform grid: ``t (T,)`` s, ``q (T, n)`` rad, ``tau (T, n)`` N·m held over each
    interval, optional ``qd (T, n)`` rad/s.

    ``noise``: per-joint standard deviation of the angle noise (rad) estimated from the samples as recorded
    (:func:`noise_level`, before any resampling; None for a hand-made Motion); ``source``: where it came from,
    for messages."""

    t: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    qd: np.ndarray | None = None
    noise: np.ndarray | None = None
    source: str = "data"

    @property
    def dt(self) -> float:
        """Sample period, s (uniform by validation)."""
        return float(self.t[1] - self.t[0])

    @property
    def duration(self) -> float:
        """Recorded time, s."""
        return float(self.t[-1] - self.t[0])


def _read_npz(path: Path) -> dict:
    try:
        loaded = np.load(path)
    except Exception as e:  # noqa: BLE001 - report any unreadable file the same way
        raise ValueError(f"data file {str(path)!r} is not a readable .npz file: {e}") from e
    if not isinstance(loaded, np.lib.npyio.NpzFile):  # a bare .npy array (or a pickle) under any name
        raise ValueError(f"data file {str(path)!r} is not an .npz archive (it holds a single "
                         f"{type(loaded).__name__}); save it with np.savez(path, t=..., q=..., tau=...)")
    with loaded:
        return dict(loaded)


def _read_csv(path: Path) -> dict:
    """Columns ``t``, ``q1..qn``, ``tau1..taun``, optional ``qd1..qdn`` of a CSV file with a header row."""
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except UnicodeDecodeError as e:
        raise ValueError(f"data file {str(path)!r} is not a text CSV file ({e})") from None
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows:
        raise ValueError(f"data file {str(path)!r} is empty (a CSV needs a header row: t, q1, ..., tau1, ...)")
    header = [c.strip() for c in rows[0]]
    col = {name: i for i, name in enumerate(header)}
    joints = sorted(int(m.group(1)) for name in header if (m := re.fullmatch(r"q(\d+)", name)))
    expected = "t, q1 ... qn, tau1 ... taun and optionally qd1 ... qdn"
    if "t" not in col or not joints:
        missing = "t" if "t" not in col else "q1"
        raise ValueError(f"{path}: missing column {missing!r} (a recording's CSV has the columns {expected}; got "
                         f"{header})")
    n = len(joints)
    for prefix in ("q", "tau"):
        for j in range(1, n + 1):
            if f"{prefix}{j}" not in col:
                raise ValueError(f"{path}: missing column '{prefix}{j}' (q has {n} columns; a recording's CSV has "
                                 f"the columns {expected}; got {header})")
    has_qd = any(f"qd{j}" in col for j in range(1, n + 1))
    if has_qd:
        for j in range(1, n + 1):
            if f"qd{j}" not in col:
                raise ValueError(f"{path}: missing column 'qd{j}' (measured velocities need one column per joint)")
    names = ["t", *(f"q{j}" for j in range(1, n + 1)), *(f"tau{j}" for j in range(1, n + 1))]
    names += [f"qd{j}" for j in range(1, n + 1)] if has_qd else []
    values = np.empty((len(rows) - 1, len(names)))
    for line, row in enumerate(rows[1:], start=2):
        for k, name in enumerate(names):
            cell = row[col[name]].strip() if col[name] < len(row) else ""
            try:
                values[line - 2, k] = float(cell)
            except ValueError:
                raise ValueError(f"{path}: line {line}, column {name!r}: {cell!r} is not a number") from None
    out = {"t": values[:, 0], "q": values[:, 1 : 1 + n], "tau": values[:, 1 + n : 1 + 2 * n]}
    if has_qd:
        out["qd"] = values[:, 1 + 2 * n :]
    return out


def _read(source) -> tuple[dict, str, np.ndarray | None]:
    """``(arrays, where, noise)`` of a recording: ``noise`` is a Motion's own estimate, else None."""
    if isinstance(source, Motion):
        return {"t": source.t, "q": source.q, "tau": source.tau, "qd": source.qd}, source.source, source.noise
    if isinstance(source, (str, Path)):
        path = Path(source)
        if not path.exists():
            raise ValueError(f"data file {str(path)!r} does not exist")
        if path.suffix.lower() == ".csv":
            return _read_csv(path), str(path), None
        return _read_npz(path), str(path), None
    if isinstance(source, dict):
        return dict(source), "data", None
    raise ValueError(f"a recording must be a path (.npz or .csv), a dict or a Motion, got {type(source).__name__}")


def _validated(data: dict, where: str):
    for key in ("t", "q", "tau"):
        if key not in data:
            raise ValueError(f"{where} is missing key {key!r} (needs 't' (T,), 'q' (T, n), 'tau' (T, n); "
                             f"got {sorted(data)})")
    for key in ("t", "q", "tau", "qd"):
        x = data.get(key)
        if x is not None and (not np.issubdtype(np.asarray(x).dtype, np.number) or np.iscomplexobj(x)):
            raise ValueError(f"{where}: {key} must hold real numbers, got dtype {np.asarray(x).dtype}")
    t = np.asarray(data["t"], dtype=np.float64)
    q = np.asarray(data["q"], dtype=np.float64)
    tau = np.asarray(data["tau"], dtype=np.float64)
    qd = None if data.get("qd") is None else np.asarray(data["qd"], dtype=np.float64)
    if t.ndim != 1 or t.shape[0] < 3:
        raise ValueError(f"{where}: t must have shape (T,) with T >= 3, got {t.shape}")
    T = t.shape[0]
    if q.ndim != 2 or q.shape[0] != T or q.shape[1] == 0:
        raise ValueError(f"{where}: q must have shape (T, n) = ({T}, n) with n >= 1 to match t, got {q.shape}")
    for name, x in (("tau", tau), ("qd", qd)):
        if x is not None and x.shape != q.shape:
            raise ValueError(f"{where}: {name} must have the shape of q {q.shape}, got {x.shape}")
    for name, x in (("t", t), ("q", q), ("tau", tau), ("qd", qd)):
        if x is not None and not np.isfinite(x).all():
            rows = np.flatnonzero(~np.isfinite(x).reshape(T, -1).all(-1))[:5].tolist()
            raise ValueError(f"{where}: {name} contains NaN or inf (rows {rows})")
    dts = np.diff(t)
    if (dts <= 0).any():
        k = int(np.flatnonzero(dts <= 0)[0])
        raise ValueError(f"{where}: t must be strictly increasing, but t[{k + 1}] = {t[k + 1]:.6g} s follows "
                         f"t[{k}] = {t[k]:.6g} s")
    return t, q, tau, qd


def _uniform(dts: np.ndarray) -> bool:
    """Whether sample intervals ``dts`` are one step (to 1e-6 of it)."""
    return bool(np.abs(dts - dts.mean()).max() <= 1e-6 * dts.mean())


def noise_level(t, q) -> np.ndarray:
    """Per-joint standard deviation (rad) of the noise on recorded angles ``q (T, n)`` at times ``t (T,)``
    (uniform or not): each sample's residual from a least-squares cubic through its nine nearest samples, scaled
    by its leverage, and a median over the samples (robust to the kinks of held-torque steps). The smooth motion
    itself leaves ``~ Δt⁴ q⁗`` in the residuals, far below encoder noise at logging rates."""
    t, q = np.asarray(t, dtype=np.float64), np.asarray(q, dtype=np.float64)
    T, half = t.shape[0], 4
    if T < 2 * half + 1:
        raise ValueError(f"noise_level needs at least {2 * half + 1} samples, got {T}")
    centers = np.arange(half, T - half)
    nbr = centers[:, None] + np.arange(-half, half + 1)
    s = t[nbr] - t[centers][:, None]
    s = s / np.abs(s).max(-1, keepdims=True)  # conditioning
    A = s[..., None] ** np.arange(4)  # (N, 9, 4)
    pinv = np.linalg.pinv(A)  # (N, 4, 9)
    hat_center = np.einsum("nk,nkj->nj", A[:, half], pinv)  # row `half` of the hat matrix
    resid = q[centers] - np.einsum("nj,njd->nd", hat_center, q[nbr])  # (N, n)
    leverage = hat_center[:, half]
    chi2_median = 0.454936  # median of chi-square with one degree of freedom
    return np.sqrt(np.median(resid**2 / (1 - leverage)[:, None], axis=0) / chi2_median)


def _lagrange4(t: np.ndarray, x: np.ndarray, tg: np.ndarray) -> np.ndarray:
    """``x (T, n)`` sampled at ``t`` interpolated at ``tg`` through the four nearest samples (cubic)."""
    j = np.clip(np.searchsorted(t, tg, side="right") - 2, 0, t.shape[0] - 4)  # nodes j .. j+3 around tg
    nodes = j[:, None] + np.arange(4)
    tn = t[nodes]
    w = np.ones((tg.shape[0], 4))
    for a in range(4):
        for b in range(4):
            if a != b:
                w[:, a] *= (tg - tn[:, b]) / (tn[:, a] - tn[:, b])
    return np.einsum("ga,gad->gd", w, x[nodes])


def resample(t, q, tau, qd=None, *, rate: float | None = None, max_gap: float | None = None,
             source: str = "data") -> Motion:
    """A recording at irregular times ``t (T,)`` put on a uniform grid (module docstring): ``q`` and ``qd`` by
    four-point cubic interpolation, ``tau`` (held from each sample to the next) averaged over each grid interval.

    Args:
        rate: the grid's rate, Hz (default: one over the median interval);
        max_gap: the longest interval accepted, s (default ``MAX_GAP_INTERVALS`` median intervals): a longer
            one is a ``ValueError`` naming ``source`` and the time;
        source: the file name for messages.
    Returns: :class:`Motion` from ``t[0]`` to the last grid time not after ``t[-1]``, with ``noise`` estimated
    from the samples as recorded.
    """
    t, q, tau, qd = _validated({"t": t, "q": q, "tau": tau, "qd": qd}, source)
    dts = np.diff(t)
    median = float(np.median(dts))
    limit = MAX_GAP_INTERVALS * median if max_gap is None else check_number(max_gap, "max_gap (s)", minimum=0,
                                                                            strict=True)
    if (dts > limit).any():
        k = int(np.flatnonzero(dts > limit)[0])
        raise ValueError(f"{source}: a gap of {dts[k] * 1e3:.1f} ms from t = {t[k]:.4f} s to {t[k + 1]:.4f} s "
                         f"exceeds max_gap = {limit * 1e3:.1f} ms (median interval {median * 1e3:.2f} ms): split "
                         f"the recording there (several recordings fit together) or raise max_gap")
    if t.shape[0] < 4:
        raise ValueError(f"{source}: resampling needs at least 4 samples, got {t.shape[0]}")
    dt = median if rate is None else 1.0 / check_number(rate, "rate (Hz)", minimum=0, strict=True)
    tg = t[0] + dt * np.arange(int(np.floor((t[-1] - t[0]) / dt * (1 + 1e-12))) + 1)
    if tg.shape[0] < 3:
        raise ValueError(f"{source}: {t[-1] - t[0]:.4g} s at {1 / dt:.4g} Hz gives fewer than 3 samples")
    impulse = np.concatenate([np.zeros((1, tau.shape[1])), np.cumsum(tau[:-1] * dts[:, None], axis=0)])
    at = np.stack([np.interp(tg, t, impulse[:, j]) for j in range(tau.shape[1])], -1)  # exact: piecewise linear
    tau_g = np.concatenate([np.diff(at, axis=0) / dt, tau[-1:]])
    q_g = _lagrange4(t, q, tg)
    qd_g = None if qd is None else _lagrange4(t, qd, tg)
    return Motion(tg, q_g, tau_g, qd_g, _noise(t, q), source)


def _noise(t, q):
    """:func:`noise_level` where there are enough samples for it, else None."""
    return noise_level(t, q) if t.shape[0] >= 9 else None


def _load(data: dict, where: str, noise, rate, max_gap) -> Motion:
    t, q, tau, qd = _validated(data, where)
    if not _uniform(np.diff(t)) or (rate is not None and abs(1.0 / rate - (t[1] - t[0])) > 1e-9 * (t[1] - t[0])):
        return resample(t, q, tau, qd, rate=rate, max_gap=max_gap, source=where)
    return Motion(t, q, tau, qd, _noise(t, q) if noise is None else noise, where)


def load_motion(source, *, rate: float | None = None, max_gap: float | None = None) -> Motion:
    """Load and validate a recording: an ``.npz`` (keys ``t``, ``q``, ``tau``, optional ``qd``), a CSV (module
    docstring), a dict of the same arrays or a :class:`Motion`.

    Irregular timestamps are put on a uniform grid (:func:`resample`; ``rate``, ``max_gap`` as there); so is a
    uniform recording when ``rate`` differs from its own. Raises ``ValueError`` naming the file and the problem: a
    missing key or column, mismatched lengths, a non-finite value, a time vector that is not strictly increasing,
    a gap above ``max_gap``.
    """
    return _load(*_read(source), rate, max_gap)


def load_motions(sources, *, rate: float | None = None, max_gap: float | None = None) -> list[Motion]:
    """Several recordings on one uniform grid step (a fit's rollouts step at one step size), each validated as
    by :func:`load_motion`. Where their sample periods differ (or are irregular) and ``rate`` is not given, all
    are resampled at one over the median interval of all of them."""
    if isinstance(sources, (str, Path, dict, Motion)):
        sources = [sources]
    raw = [_read(s) for s in sources]
    if not raw:
        raise ValueError("no recording given")
    if rate is None:
        steps = [np.diff(_validated(d, w)[0]) for d, w, _ in raw]
        means = [s.mean() for s in steps]
        if not all(_uniform(s) for s in steps) or max(means) - min(means) > 1e-9 * min(means):
            rate = 1.0 / float(np.median(np.concatenate(steps)))
    return [_load(d, w, noise, rate, max_gap) for d, w, noise in raw]


def save_motion(motion: Motion, path) -> None:
    """Write ``motion`` as ``.npz`` or ``.csv`` (by the suffix of ``path``), readable by :func:`load_motion`."""
    path = Path(path)
    if path.suffix.lower() != ".csv":
        arrays = {"t": motion.t, "q": motion.q, "tau": motion.tau}
        if motion.qd is not None:
            arrays["qd"] = motion.qd
        np.savez(path, **arrays)
        return
    n = motion.q.shape[1]
    names = ["t", *(f"q{j}" for j in range(1, n + 1)), *(f"tau{j}" for j in range(1, n + 1))]
    cols = [motion.t[:, None], motion.q, motion.tau]
    if motion.qd is not None:
        names += [f"qd{j}" for j in range(1, n + 1)]
        cols.append(motion.qd)
    np.savetxt(path, np.concatenate(cols, axis=1), delimiter=",", header=",".join(names), comments="",
               fmt="%.17g")
