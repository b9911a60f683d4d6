"""Chains as JSON files: :func:`save_chain` writes a planar or spatial chain's parameters (geometry, inertia,
joint models, limits) and any extra entries, :func:`load_chain` reads them back with every entry checked."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from .chain import PlanarChain, SerialChain, SpatialChain

__all__ = ["save_chain", "load_chain"]


def _tolist(t: torch.Tensor):
    return t.detach().cpu().to(torch.float64).tolist()


def save_chain(chain: SerialChain, path, **extra) -> None:
    """Write a chain (and any JSON-serialisable ``extra`` entries) to a JSON file :func:`load_chain` reads."""
    d = {"type": type(chain).__name__, "a": _tolist(chain.a), "b": _tolist(chain.b), "mass": _tolist(chain.mass),
         "inertia": _tolist(chain.inertia), "gravity": _tolist(chain.gravity), "base": _tolist(chain.base),
         "damping": _tolist(chain.damping), "friction": _tolist(chain.friction),
         "friction_velocity": _tolist(chain.friction_velocity), "armature": _tolist(chain.armature),
         "limits": {k: _tolist(t) for k, t in chain.limits._asdict().items()},
         "joint_types": list(chain.joint_types), "axes": _tolist(chain.axes)}
    if isinstance(chain, SpatialChain):
        d.update(rotations=_tolist(chain.rotations))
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
        common.update({k: f(k) for k in ("friction", "friction_velocity", "armature") if k in d})  # optional
        if "joint_types" in d:
            common["joint_types"] = d["joint_types"]
        if "limits" in d:
            limits = d["limits"]
            if not isinstance(limits, dict):
                raise ValueError(f"'limits' must be an object of arrays, got {limits!r}")
            common["limits"] = {k: torch.tensor(v, dtype=torch.float64) for k, v in limits.items()}
        if kind == "PlanarChain":
            return PlanarChain(**common, **({"axes": f("axes")} if "axes" in d else {}))
        return SpatialChain(axes=f("axes"), rotations=f("rotations"), **common)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
