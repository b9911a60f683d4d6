"""Spatial chains against MuJoCo, Pinocchio and pytorch-kinematics, autograd, and Lagrangian identities."""

import mujoco
import numpy as np
import pinocchio as pin
import pytest
import torch
from conftest import random_spatial_chain

import torchdyn_arm as tda
from torchdyn_arm.export import to_mjcf, to_pinocchio

ATOL = 1e-9


def rand_state(n, seed, batch=()):
    g = torch.Generator().manual_seed(seed)
    return tuple(torch.randn(*batch, n, generator=g) for _ in range(3))


@pytest.mark.parametrize("n", range(1, 8))
def test_matches_pinocchio_crba_rnea_aba(n):
    chain = random_spatial_chain(n, seed=n)
    model = to_pinocchio(chain)
    data = model.createData()
    q, qd, tau = rand_state(n, seed=10 + n)
    qn, vn, tn = q.numpy(), qd.numpy(), tau.numpy()
    M = pin.crba(model, data, qn)
    M = np.triu(M) + np.triu(M, 1).T
    np.testing.assert_allclose(chain.mass_matrix(q).numpy(), M, atol=ATOL)
    np.testing.assert_allclose(chain.bias_forces(q, qd).numpy(), pin.nonLinearEffects(model, data, qn, vn), atol=ATOL)
    qdd = chain.forward_dynamics(q, qd, tau)
    np.testing.assert_allclose(qdd.numpy(), pin.aba(model, data, qn, vn, tn), atol=ATOL)
    np.testing.assert_allclose(chain.inverse_dynamics(q, qd, qdd).numpy(), tn, atol=ATOL)


@pytest.mark.parametrize("n", [1, 3, 7])
def test_wrenches_match_pinocchio_aba_with_fext(n):
    chain = random_spatial_chain(n, seed=20 + n)
    model = to_pinocchio(chain)
    data = model.createData()
    q, qd, tau = rand_state(n, seed=30 + n)
    g = torch.Generator().manual_seed(n)
    wrenches = [tda.Wrench(link=i, force=torch.randn(3, generator=g), torque=torch.randn(3, generator=g),
                           point=torch.randn(3, generator=g)) for i in range(n)]
    kin = chain.kinematics(q)
    fext = [pin.Force.Zero()]
    for i, w in enumerate(wrenches):
        R, p = kin.rot[i].numpy(), kin.joints[i].numpy()
        P = kin.com[i].numpy() + R @ w.point.numpy()  # world point of application
        f = w.force.numpy()
        torque_at_joint = np.cross(P - p, f) + w.torque.numpy()
        fext.append(pin.Force(R.T @ f, R.T @ torque_at_joint))  # local frame, at the joint origin
    ref = pin.aba(model, data, q.numpy(), qd.numpy(), tau.numpy(), fext)
    np.testing.assert_allclose(chain.forward_dynamics(q, qd, tau, wrenches).numpy(), ref, atol=ATOL)


@pytest.mark.parametrize("n", [1, 2, 4, 7])
def test_matches_mujoco_forward_with_xfrc_applied(n):
    chain = random_spatial_chain(n, seed=40 + n)
    m = mujoco.MjModel.from_xml_string(to_mjcf(chain))
    d = mujoco.MjData(m)
    q, qd, tau = rand_state(n, seed=50 + n)
    g = torch.Generator().manual_seed(60 + n)
    forces, torques = torch.randn(n, 3, generator=g), torch.randn(n, 3, generator=g)
    d.qpos[:], d.qvel[:], d.ctrl[:] = q.numpy(), qd.numpy(), tau.numpy()
    d.xfrc_applied[1:, :3], d.xfrc_applied[1:, 3:] = forces.numpy(), torques.numpy()  # at each COM, world frame
    mujoco.mj_forward(m, d)
    M = np.zeros((n, n))
    mujoco.mj_fullM(m, d, M)
    np.testing.assert_allclose(chain.mass_matrix(q).numpy(), M, atol=ATOL)
    np.testing.assert_allclose(chain.bias_forces(q, qd).numpy(), d.qfrc_bias, atol=ATOL)
    wrenches = [tda.Wrench(i, forces[i], torque=torques[i]) for i in range(n)]
    np.testing.assert_allclose(chain.forward_dynamics(q, qd, tau, wrenches).numpy(), d.qacc, atol=ATOL)
    # kinematics: COM (xipos), joint frames (xpos, xquat)
    com, quat = chain.forward_kinematics(q)
    np.testing.assert_allclose(com.numpy(), d.xipos[1:], atol=ATOL)
    np.testing.assert_allclose(chain.joint_positions(q)[:-1].numpy(), d.xpos[1:], atol=ATOL)
    sign = np.sign((quat.numpy() * d.xquat[1:]).sum(-1, keepdims=True))
    np.testing.assert_allclose(quat.numpy() * sign, d.xquat[1:], atol=ATOL)
    lq = chain.link_quaternions(q).numpy()
    np.testing.assert_allclose(lq * np.sign((lq * d.xquat[1:]).sum(-1, keepdims=True)), d.xquat[1:], atol=ATOL)


@pytest.mark.parametrize("rotations", [False, True])
def test_forward_kinematics_matches_pytorch_kinematics(rotations):
    import pytorch_kinematics as pk

    chain = random_spatial_chain(7, seed=70, rotations=rotations)
    # pytorch-kinematics builds a URDF chain in float32 (joint axes, origins; .to(float64) comes after the
    # rounding), so 1e-6 is its precision here; the float64 check of the same frames is against MuJoCo above.
    tol = 1e-6
    pkc = pk.build_serial_chain_from_urdf(tda.to_urdf(chain), "link7").to(dtype=torch.float64)
    q = torch.randn(5, 7)
    fk = pkc.forward_kinematics(q, end_only=False)
    joints = chain.joint_positions(q)
    rot = chain.kinematics(q).rot
    for i in range(7):
        T = fk[f"link{i + 1}"].get_matrix()
        torch.testing.assert_close(T[:, :3, 3], joints[:, i], atol=tol, rtol=0)
        torch.testing.assert_close(T[:, :3, :3], rot[:, i], atol=tol, rtol=0)


@pytest.mark.parametrize("link", [2, 4])
def test_frame_jacobian_matches_pinocchio_and_pytorch_kinematics(link):
    import pytorch_kinematics as pk

    chain = random_spatial_chain(5, seed=80 + link)
    q, _, _ = rand_state(5, seed=link, batch=(3,))
    point = torch.tensor([0.1, -0.2, 0.3])
    J = chain.frame_jacobian(q, link, point)
    assert J.shape == (3, 6, 5)
    model = to_pinocchio(chain)
    frame = model.addFrame(pin.Frame("point", link + 1, 0, pin.SE3(np.eye(3), (chain.a[link] + point).numpy()),
                                     pin.FrameType.OP_FRAME))
    data = model.createData()
    for k in range(3):
        ref = pin.computeFrameJacobian(model, data, q[k].numpy(), frame, pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(J[k].numpy(), ref, atol=ATOL)
    # pytorch-kinematics (float32 geometry, as above): the chain up to the link, location in its frame
    pkc = pk.build_serial_chain_from_urdf(tda.to_urdf(chain), f"link{link + 1}").to(dtype=torch.float64)
    ref = pkc.jacobian(q[:, : link + 1], locations=(chain.a[link] + point).expand(3, 3))
    torch.testing.assert_close(J[..., : link + 1], ref, atol=1e-6, rtol=0)
    assert (J[..., link + 1:] == 0).all()
    # the COM (no point) is the link's rows of K(q) with ω turned into world axes
    Jc = chain.frame_jacobian(q, link)
    K = chain.kinematics(q).K[:, link]
    torch.testing.assert_close(Jc[:, :3], K[:, :3])
    torch.testing.assert_close(Jc[:, 3:], chain.kinematics(q).rot[:, link] @ K[:, 3:])


def test_kinematic_jacobian_matches_autograd_through_quaternions():
    chain = random_spatial_chain(5, seed=80)
    q = torch.randn(5)

    def pos(q):
        return chain.forward_kinematics(q)[0]

    Jr = torch.autograd.functional.jacobian(pos, q)  # (n, 3, n)
    Jq = torch.autograd.functional.jacobian(chain.link_quaternions, q)  # (n, 4, n)
    Gt = tda.quaternion.attitude_jacobian(chain.link_quaternions(q)).transpose(-1, -2)
    Jw = 2 * Gt @ Jq  # body angular velocity rows: ω = 2 G(Q)ᵀ Q̇
    K_ref = torch.cat([Jr, Jw], dim=-2).reshape(30, 5)
    torch.testing.assert_close(chain.kinematic_jacobian(q), K_ref)


def test_kdot_matches_directional_derivative_of_K():
    chain = random_spatial_chain(4, seed=81)
    q, qd, _ = rand_state(4, seed=82)
    _, Kd = torch.func.jvp(lambda x: chain.kinematics(x).K, (q,), (qd,))
    torch.testing.assert_close(chain.kinematics(q, qd).Kdot, Kd)


def test_dT_dq_matches_autograd():
    chain = random_spatial_chain(4, seed=83)
    q, qd, _ = rand_state(4, seed=84)
    q = q.requires_grad_(True)
    (ref,) = torch.autograd.grad(chain.lagrangian(q, qd), q)
    dL, p = chain.lagrangian_gradient(q.detach(), qd)
    torch.testing.assert_close(dL, ref)
    torch.testing.assert_close(p, chain.mass_matrix(q.detach()) @ qd)


def test_dtau_dqdd_is_mass_matrix():
    chain = random_spatial_chain(4, seed=85, damping=True)
    q, qd, qdd = rand_state(4, seed=86)
    J = torch.autograd.functional.jacobian(lambda a: chain.inverse_dynamics(q, qd, a), qdd)
    torch.testing.assert_close(J, chain.mass_matrix(q))


def test_Mdot_minus_2C_is_skew_symmetric():
    chain = random_spatial_chain(4, seed=87)
    q, qd, _ = rand_state(4, seed=88)
    dM = torch.autograd.functional.jacobian(chain.mass_matrix, q)  # dM[k, j, i] = ∂M_kj/∂q_i
    # Christoffel form of C: C_kj = Σ_i ½ (∂_i M_kj + ∂_j M_ki - ∂_k M_ij) q̇_i
    C = 0.5 * (torch.einsum("kji,i->kj", dM, qd) + torch.einsum("kij,i->kj", dM, qd)
               - torch.einsum("ijk,i->kj", dM, qd))
    torch.testing.assert_close(C @ qd, chain.bias_forces(q, qd) - chain.gravity_forces(q))
    Mdot = torch.einsum("kji,i->kj", dM, qd)
    S = Mdot - 2 * C
    torch.testing.assert_close(S, -S.T)


@pytest.mark.parametrize("shape", [(), (1,), (5,), (3, 4)])
def test_batched_equals_per_sample_loop(shape):
    chain = random_spatial_chain(3, seed=89)
    q, qd, tau = rand_state(3, seed=90, batch=shape)
    f = torch.randn(*shape, 3)
    wr = lambda f: [tda.Wrench(1, f, torque=torch.tensor([0.1, 0.0, -0.2]))]
    out = chain.forward_dynamics(q, qd, tau, wr(f))
    assert out.shape == (*shape, 3)
    ref = torch.stack([chain.forward_dynamics(a, b, c, wr(x)) for a, b, c, x in
                       zip(q.reshape(-1, 3), qd.reshape(-1, 3), tau.reshape(-1, 3), f.reshape(-1, 3), strict=True)])
    torch.testing.assert_close(out.reshape(-1, 3), ref)
    K = chain.kinematic_jacobian(q)
    assert K.shape == (*shape, 18, 3)
    loop = torch.stack([chain.kinematic_jacobian(x) for x in q.reshape(-1, 3)])
    torch.testing.assert_close(K.reshape(-1, 18, 3), loop)


def test_gradcheck_forward_dynamics_wrt_state_torque_and_masses():
    base = random_spatial_chain(3, seed=91)
    q, qd, tau = (x.requires_grad_(True) for x in rand_state(3, seed=92, batch=(2,)))
    mass = base.mass.clone().requires_grad_(True)

    def f(q, qd, tau, mass):
        chain = tda.SpatialChain(base.axes, base.a, base.b, mass, base.inertia, rotations=base.rotations)
        return chain.forward_dynamics(q, qd, tau, [tda.Wrench(2, torch.tensor([0.3, -1.0, 0.5]))])

    assert torch.autograd.gradcheck(f, (q, qd, tau, mass))


def test_constructor_tensors_keep_their_graph():
    base = random_spatial_chain(2, seed=93)
    mass = base.mass.clone().requires_grad_(True)
    chain = tda.SpatialChain(base.axes, base.a, base.b, 2 * mass, base.inertia)  # a non-leaf tensor
    chain.energy(torch.randn(2), torch.randn(2)).backward()
    assert mass.grad is not None and torch.isfinite(mass.grad).all() and (mass.grad != 0).any()


def test_make_learnable_keeps_values_and_constraints():
    chain = random_spatial_chain(3, seed=94, damping=True)
    q, qd, tau = rand_state(3, seed=95)
    before = chain.forward_dynamics(q, qd, tau)
    chain.make_learnable("mass", "inertia", "damping", "a")
    torch.testing.assert_close(chain.forward_dynamics(q, qd, tau), before)
    params = dict(chain.named_parameters())
    assert {"parametrizations.mass.original", "parametrizations.inertia.original", "a"} <= set(params)
    g = torch.Generator().manual_seed(96)  # seeded: the global stream made eigenvalues ~1e-15 on some runs
    with torch.no_grad():  # any unconstrained value still gives a physical model
        for p in chain.parameters():
            p.add_(2 * torch.randn(p.shape, generator=g, dtype=p.dtype))
    assert (chain.mass > 0).all() and (torch.linalg.eigvalsh(chain.inertia) > 0).all()
    chain.forward_dynamics(q, qd, tau).sum().backward()
    assert all(p.grad is not None for p in chain.parameters())
