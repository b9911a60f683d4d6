"""The algorithms run over a parent array: a kinematic tree's kinematics, mass matrix, inverse dynamics,
Lagrangian gradient and Jacobian against MuJoCo's model of the same tree (an independent implementation), and
the serial chain as the case ``parent[i] = i - 1``."""

import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest
import torch

import torchdyn_arm as tda
from torchdyn_arm import fused_core, kernels
from torchdyn_arm.algebra import Dual
from torchdyn_arm.algorithms.crba import mass_matrix
from torchdyn_arm.algorithms.kinematics import kinematics
from torchdyn_arm.algorithms.lagrangian import dynamics_terms
from torchdyn_arm.algorithms.model import unpack
from torchdyn_arm.algorithms.rnea import inverse_dynamics
from torchdyn_arm.export import spatial_arrays, to_mjcf
from torchdyn_arm.structure import Structure, tree_structure

# two branches on link 1, a second branch on link 0; and two roots on the base
TREES = [(-1, 0, 1, 1, 0), (-1, 0, -1, 2)]


def tree_mjcf(chain, parents) -> str:
    """The chain's MJCF (:func:`to_mjcf`) with its bodies re-nested by ``parents``: link i's frame at its
    parent's distal point ``a_k + b_k`` (parent frame; a root at the base point), with the same joint rotation
    ``F_i``, axis and inertia."""
    root = ET.fromstring(to_mjcf(chain))
    world = root.find("worldbody")
    bodies = {b.get("name"): b for b in world.iter("body")}
    links = [bodies[f"link{i + 1}"] for i in range(len(parents))]
    for body in list(world.iter("body")):
        for child in list(body.findall("body")):
            body.remove(child)
    for child in list(world.findall("body")):
        world.remove(child)
    p = spatial_arrays(chain)
    for i, k in enumerate(parents):
        pos = p["base"] if k < 0 else p["a"][k] + p["b"][k]
        links[i].set("pos", " ".join(f"{x:.17g}" for x in pos))
        (world if k < 0 else links[k]).append(links[i])
    return ET.tostring(root, encoding="unicode")


def _state(n, B, seed):
    g = torch.Generator().manual_seed(seed)
    r = lambda: torch.randn(B, n, generator=g, dtype=torch.float64)
    return r(), r(), r()


def _mujoco(chain, parents, q, v, a):
    """Per sample: MuJoCo's M, bias C q̇ + G, inverse dynamics with q̈ = a, COM positions and link quaternions,
    COM Jacobians (world linear, world angular), and M at q ± ε e_j for the finite-difference ∂T/∂q."""
    model = mujoco.MjModel.from_xml_string(tree_mjcf(chain, parents))
    data = mujoco.MjData(model)
    n = model.nv
    out = {k: [] for k in ("M", "bias", "tau", "com", "quat", "jacp", "jacr", "dT", "dU")}

    def at(qk):
        data.qpos[:] = qk
        mujoco.mj_forward(model, data)
        M = np.zeros((n, n))
        mujoco.mj_fullM(model, data, M)
        U = -sum(model.body_mass[b] * model.opt.gravity @ data.xipos[b] for b in range(1, n + 1))
        return M, U

    for qk, vk, ak in zip(q.numpy(), v.numpy(), a.numpy(), strict=True):
        eps = 1e-6
        dT, dU = [], []
        for j in range(n):
            (Mp, Up), (Mm, Um) = at(qk + eps * np.eye(n)[j]), at(qk - eps * np.eye(n)[j])
            dT.append(0.5 * vk @ (Mp - Mm) @ vk / (2 * eps))
            dU.append((Up - Um) / (2 * eps))
        data.qpos[:], data.qvel[:] = qk, vk
        mujoco.mj_forward(model, data)
        M = np.zeros((n, n))
        mujoco.mj_fullM(model, data, M)
        data.qacc[:] = ak  # after mj_forward, which sets the forward dynamics' acceleration
        res = np.zeros(n)
        mujoco.mj_rne(model, data, 1, res)
        jacs = []
        for b in range(1, n + 1):
            jp, jr = np.zeros((3, n)), np.zeros((3, n))
            mujoco.mj_jacBodyCom(model, data, jp, jr, b)
            jacs.append((jp, jr))
        for key, x in (("M", M), ("bias", data.qfrc_bias.copy()), ("tau", res), ("com", data.xipos[1:].copy()),
                       ("quat", data.xquat[1:].copy()), ("jacp", np.stack([j[0] for j in jacs])),
                       ("jacr", np.stack([j[1] for j in jacs])), ("dT", np.array(dT)), ("dU", np.array(dU))):
            out[key].append(x)
    return {k: np.stack(x) for k, x in out.items()}


@pytest.mark.parametrize("parents", TREES)
@pytest.mark.parametrize("prismatic", [False, True])
def test_a_tree_matches_mujoco(parents, prismatic):
    """Every recursion over the parent array: kinematics (COMs, quaternions), the CRBA mass matrix, RNEA's bias
    and inverse dynamics, the Lagrangian gradient's ∂L/∂q̇ = M q̇, ∂L/∂q (to 1e-6: central differences of
    MuJoCo's M and potential) and the kinematic Jacobian of every link, to 1e-9, for a spatial tree with and without a
    prismatic joint on a branch."""
    n = len(parents)
    chain = tda.testing.random_spatial_chain(n, seed=3)
    if prismatic:
        chain = tda.SpatialChain(axes=chain.axes, a=chain.a, b=chain.b, mass=chain.mass, inertia=chain.inertia,
                                 base=chain.base, rotations=chain.rotations,
                                 joint_types=["revolute"] * (n - 1) + ["prismatic"])
    B = 3
    q, v, a = _state(n, B, seed=1)
    ref = _mujoco(chain, parents, q, v, a)
    st = tree_structure("spatial", parents, prismatic=chain.prismatic if prismatic else ())
    P = kernels.kernel_params(chain, q)
    cols = lambda x: [Dual(c) for c in x.t().contiguous()]
    rows = lambda xs: torch.stack([x.v if isinstance(x, Dual) else x for x in xs], -1)
    close = lambda x, y: torch.testing.assert_close(x, torch.as_tensor(y), atol=1e-9, rtol=1e-9)

    kin = kinematics(st, unpack(st, P), cols(q))
    close(torch.stack([rows(r) for r in kin.r], -2), ref["com"])
    M = torch.stack([torch.stack(row, -1) for row in mass_matrix(st, P, cols(q))], -2)
    close(M, ref["M"])
    close(rows(inverse_dynamics(st, P, cols(q), cols(v), damping=False)), ref["bias"])
    close(rows(inverse_dynamics(st, P, cols(q), cols(v), cols(a), damping=False)), ref["tau"])
    A, Bm = dynamics_terms(st, P, cols(q), cols(v), damping=False)
    close(rows(Bm), (ref["M"] @ v.numpy()[..., None])[..., 0])
    torch.testing.assert_close(rows(A), torch.as_tensor(ref["dT"] - ref["dU"]), atol=1e-6, rtol=1e-6)  # differences
    com, quat = fused_core.fk_kernel(st, P, (q.t().contiguous(), fused_core.quaternion_factors(chain, q)), ())
    close(com, ref["com"])
    close(quat * torch.sign((quat * torch.as_tensor(ref["quat"])).sum(-1, keepdim=True)), ref["quat"])
    J = fused_core.jacobian_kernel(st, P, (q.t().contiguous(),), ()).reshape(B, n, 6, n)
    close(J[:, :, :3], ref["jacp"])
    rot = torch.stack([torch.stack([torch.stack([x.v for x in row], -1) for row in R], -2) for R in kin.rot], 1)
    close(J[:, :, 3:], rot.transpose(-1, -2) @ torch.as_tensor(ref["jacr"]))


def test_a_planar_tree_matches_mujoco():
    """A planar tree (branches on link 0) through the same recursions: mass matrix and bias against MuJoCo."""
    parents = (-1, 0, 0, 2)
    chain = tda.testing.random_planar_chain(4, seed=2)
    q, v, _ = _state(4, 2, seed=4)
    ref = _mujoco(chain, parents, q, v, torch.zeros_like(q))
    st = tree_structure("planar", parents)
    P = kernels.kernel_params(chain, q)
    cols = lambda x: [Dual(c) for c in x.t().contiguous()]
    M = torch.stack([torch.stack(row, -1) for row in mass_matrix(st, P, cols(q))], -2)
    torch.testing.assert_close(M, torch.as_tensor(ref["M"]), atol=1e-9, rtol=1e-9)
    bias = torch.stack(inverse_dynamics(st, P, cols(q), cols(v), damping=False), -1)
    torch.testing.assert_close(bias, torch.as_tensor(ref["bias"]), atol=1e-9, rtol=1e-9)


def test_a_serial_parent_array_is_the_chain():
    """Giving a chain's own parent array builds the chain's structure (no second specialization), and the
    structure's tree queries describe a serial chain; a parent that is not an earlier link is refused."""
    st = tree_structure("spatial", (-1, 0, 1))
    assert st == Structure("spatial", 3, (), False)
    assert [st.parent(i) for i in range(3)] == [-1, 0, 1]
    assert [st.children(j) for j in (-1, 0, 1, 2)] == [(0,), (1,), (2,), ()]
    assert st.supports(2) == (0, 1, 2)
    tree = tree_structure("spatial", (-1, 0, 1, 1, 0))
    assert tree.children(1) == (2, 3) and tree.children(0) == (1, 4) and tree.supports(4) == (0, 4)
    for parents in [(0, 0), (-1, 1), (-1, 0, 3), ()]:
        with pytest.raises(ValueError, match="parents must list"):
            tree_structure("spatial", parents)
