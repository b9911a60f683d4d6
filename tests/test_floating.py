"""Floating-base systems: RigidBody and FloatingBaseChain on the shared variational integrator.

References: MuJoCo's free joint (mass matrix, accelerations, a tumbling rollout), Newton–Euler, closed forms
(the parabola), invariants (momentum, energy, |Q| = 1), the Dzhanibekov effect, autograd and finite differences.
"""

import math

import numpy as np
import pytest
import torch
from oracles import FloatingJacobianForm

import torchdyn_arm as tda
from torchdyn_arm import quaternion as quat
from torchdyn_arm.discrete import del_terms, discrete_lagrangian
from torchdyn_arm.export import to_mjcf
from torchdyn_arm.floating import FloatingSystem

mujoco = pytest.importorskip("mujoco")

J_BODY = [[2.0, 0.1, 0.0], [0.1, 2.5, 0.2], [0.0, 0.2, 3.0]]  # a physical body (triangle inequality)


def unit(g, *shape):
    return quat.normalize(torch.randn(*shape, 4, generator=g))


def arm_chain(g, gravity=(0.0, 0.0, -9.81)):
    return tda.SpatialChain(
        axes=[[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]],
        a=[[0.2, 0.0, 0.0], [0.25, 0.0, 0.05]],
        b=[[0.2, 0.0, 0.0], [0.25, 0.0, 0.0]],
        mass=[0.5, 0.4],
        inertia=[[[0.01, 0.001, 0.0], [0.001, 0.02, 0.0], [0.0, 0.0, 0.02]],
                 [[0.01, 0.0, 0.0], [0.0, 0.03, 0.002], [0.0, 0.002, 0.03]]],
        base=[0.3, 0.0, 0.1], rotations=unit(g, 2), gravity=gravity,
    )


def floating_arm(g, gravity=(0.5, 0.0, -9.81), joint_types=None):
    base = tda.RigidBody(3.0, [[0.2, 0.01, 0.0], [0.01, 0.3, 0.0], [0.0, 0.0, 0.4]], gravity=gravity)
    a = arm_chain(g)
    if joint_types:
        a = tda.SpatialChain(a.axes, a.a, a.b, a.mass, a.inertia, base=a.base, rotations=a.rotations,
                             joint_types=joint_types)
    return tda.FloatingBaseChain(base, a)


def random_state(system, g, batch=()):
    q = torch.cat([torch.randn(*batch, 3, generator=g), unit(g, *batch),
                   torch.randn(*batch, system.num_joints, generator=g)], dim=-1)
    return q, torch.randn(*batch, system.nv, generator=g)


# -- the group hooks --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["body", "arm"])
def test_del_terms_are_the_derivatives_of_the_discrete_lagrangian(kind):
    """The analytic pullback through the geodesic midpoint and ω = (2/h) Hᵀ L(Q0)ᵀ Q1 equals autograd of L_d
    along retractions, i.e. D₁L_d and D₂L_d on the group (forcing off)."""
    g = torch.Generator().manual_seed(0)
    system = tda.RigidBody(2.0, J_BODY) if kind == "body" else floating_arm(g)
    q0, _ = random_state(system, g, (5,))
    h = 0.05
    q1 = system.retract(q0, 0.3 * torch.randn(5, system.nv, generator=g))
    d0 = torch.zeros(5, system.nv, requires_grad=True)
    d1 = torch.zeros(5, system.nv, requires_grad=True)
    Ld = discrete_lagrangian(system, system.retract(q0, d0), system.retract(q1, d1), h).sum()
    g0, g1 = torch.autograd.grad(Ld, (d0, d1))
    minus, plus = del_terms(system, q0, q1, h)
    torch.testing.assert_close(minus, g0, atol=1e-12, rtol=1e-12)
    torch.testing.assert_close(plus, g1, atol=1e-12, rtol=1e-12)


def test_retract_stays_unit_and_composes():
    g = torch.Generator().manual_seed(1)
    body = tda.RigidBody(1.0, [1.0, 2.0, 3.0])
    q, _ = random_state(body, g, (4,))
    d = torch.randn(4, 6, generator=g)
    out = body.retract(q, d)
    torch.testing.assert_close(torch.linalg.vector_norm(out[:, 3:7], dim=-1), torch.ones(4), atol=1e-15, rtol=0)
    torch.testing.assert_close(out[:, :3], q[:, :3] + d[:, :3])
    # the attitude moves by the body-frame rotation vector: R' = R exp([δφ]×)
    R0, R1 = quat.to_matrix(q[:, 3:7]), quat.to_matrix(out[:, 3:7])
    torch.testing.assert_close(R0.transpose(-1, -2) @ R1, quat.to_matrix(quat.exp(d[:, 3:6])))


# -- continuous dynamics against MuJoCo and Newton–Euler ---------------------------------------------------------


def test_floating_arm_matches_mujoco_free_joint():
    """Mass matrix, accelerations (gravity, joint torques, wrenches on the base and a link) and COM positions
    against MuJoCo's free joint + hinges: qpos = [r, Q, θ], qvel = [v world, ω body, θ̇] are the same coordinates."""
    g = torch.Generator().manual_seed(2)
    fb = floating_arm(g)
    m = mujoco.MjModel.from_xml_string(to_mjcf(fb))
    d = mujoco.MjData(m)
    for _ in range(3):
        q, v = random_state(fb, g)
        tau = torch.randn(2, generator=g)
        f0, t0, f2 = (torch.randn(3, generator=g) for _ in range(3))
        d.qpos[:], d.qvel[:], d.ctrl[:] = q.numpy(), v.numpy(), tau.numpy()
        d.xfrc_applied[:] = 0
        d.xfrc_applied[1, :3], d.xfrc_applied[1, 3:] = f0.numpy(), t0.numpy()  # base, at its COM, world frame
        d.xfrc_applied[3, :3] = f2.numpy()  # second arm link, at its COM
        mujoco.mj_forward(m, d)
        M = np.zeros((8, 8))
        mujoco.mj_fullM(m, d, M)
        np.testing.assert_allclose(fb.mass_matrix(q).numpy(), M, atol=1e-12)
        wrenches = [tda.Wrench(0, f0, torque=t0), tda.Wrench(2, f2)]
        np.testing.assert_allclose(fb.forward_dynamics(q, v, tau, wrenches).numpy(), d.qacc, atol=1e-10)
        np.testing.assert_allclose(fb.forward_kinematics(q)[0].numpy(), d.xipos[1:], atol=1e-12)
        np.testing.assert_allclose(fb.forward_kinematics(q)[1].numpy(), d.xquat[1:] * np.sign(d.xquat[1:, :1])
                                   * np.sign(fb.forward_kinematics(q)[1][:, :1].numpy()), atol=1e-12)


def test_floating_base_kinematics_equal_the_tensor_composition():
    """Poses, ``K`` and ``V = K ν`` of the step's recursion with the base's motion (the link velocities'
    tangents along ν) against the oracle's composition of the arm's cumulative-sum kinematics with the base pose
    and twist; a prismatic arm joint, a shared velocity over a batch of configurations, unbatched, poses only."""
    g = torch.Generator().manual_seed(11)
    for joint_types in (None, ["prismatic", "revolute"]):
        fb = floating_arm(g, joint_types=joint_types)
        q, v = random_state(fb, g, (4,))
        for qq, vv in ((q, v), (q, v[0]), (q[1], v[1])):
            got, want = fb.kinematics(qq, vv), FloatingJacobianForm(fb).kinematics(qq, vv)
            for name in ("rot", "com", "joints", "K", "V", "omega"):
                torch.testing.assert_close(getattr(got, name), getattr(want, name), atol=1e-12, rtol=1e-12)
        def along_tangents(kinematics):  # gradients through the eager code, along the retraction
            d = torch.zeros(4, fb.nv, requires_grad=True)
            kin = kinematics(fb.retract(q, d), v)
            return torch.autograd.grad((kin.K ** 2).sum() + kin.com.sum() + (kin.V ** 3).sum(), d)[0]

        torch.testing.assert_close(along_tangents(fb.kinematics), along_tangents(FloatingJacobianForm(fb).kinematics),
                                   atol=1e-10, rtol=1e-10)
        poses = fb.kinematics(q, jacobian=False)
        assert poses.K is None and poses.V is None
        torch.testing.assert_close(poses.com, FloatingJacobianForm(fb).kinematics(q).com, atol=1e-12, rtol=1e-12)


def assert_equal_over_broadcasts(f, ref, q, v):
    """``f(q, v)`` = ``ref(q, v)`` (tuples of tensors) for equal, broadcast and unbatched-against-batched inputs."""
    for qq, vv in ((q, v), (q[:1], v), (q[0], v[1])):
        for a, b in zip(f(qq, vv), ref(qq, vv), strict=True):
            torch.testing.assert_close(a, b, atol=1e-12, rtol=1e-12)


def test_floating_base_lagrangian_gradient_mass_and_energy_equal_the_jacobian_form():
    """∂̃L/∂q and ∂L/∂ν of FloatingBaseChain (its kernels' recursion) against autograd of the Jacobian-form
    Lagrangian (the oracle, tests/oracles.py), with gravity off the axes, broadcasting batch dims, and their own
    derivatives (the implicit gradient needs them); the mass matrix and kinetic energy likewise."""
    g = torch.Generator().manual_seed(5)
    fb = floating_arm(g, gravity=(0.3, -0.2, -9.81))
    fb.arm.armature.copy_(0.05 * torch.rand(fb.num_joints, generator=g))
    oracle = FloatingJacobianForm(fb)
    q, v = random_state(fb, g, (4,))
    assert_equal_over_broadcasts(fb.lagrangian_gradient, oracle.lagrangian_gradient, q, v)
    torch.testing.assert_close(fb.mass_matrix(q), oracle.mass_matrix(q), atol=1e-12, rtol=1e-12)
    torch.testing.assert_close(fb.kinetic_energy(q, v), oracle.kinetic_energy(q, v), atol=1e-12, rtol=1e-12)
    vg = v.clone().requires_grad_()
    w = torch.randn(4, fb.nv, generator=g)
    da = torch.autograd.grad((fb.lagrangian_gradient(q, vg)[0] * w).sum(), vg)[0]
    db = torch.autograd.grad((oracle.lagrangian_gradient(q, vg)[0] * w).sum(), vg)[0]
    torch.testing.assert_close(da, db, atol=1e-11, rtol=1e-11)


def test_rigid_body_generalized_force_is_the_world_moment_in_the_body_frame():
    """A rigid body's ``[f; body torque]`` of wrenches from the step's decoding against the moment about the COM
    formed in the world frame, ``Rᵀ (τ + (R c) × f)``, rotated to the body; batched, shared and unbatched
    wrenches. The deprecated ``wrench.spatial_wrench_row`` answers through it."""
    g = torch.Generator().manual_seed(3)
    body = tda.RigidBody(2.0, J_BODY)
    q = torch.cat([torch.randn(5, 3, generator=g), unit(g, 5)], -1)
    r = lambda *s: torch.randn(*s, generator=g)
    wrenches = [tda.Wrench(0, r(5, 3), torque=r(3), point=r(5, 3)), tda.Wrench(0, r(3), point=r(3)),
                tda.Wrench(0, r(5, 3), torque=r(5, 3))]

    def world_moments(q, wrenches):
        R = quat.to_matrix(q[..., 3:])
        out = torch.zeros(*q.shape[:-1], 6)
        for w in wrenches:
            f = w.force.expand(*q.shape[:-1], 3)
            moment = torch.zeros_like(f) if w.torque is None else w.torque.expand_as(f)
            if w.point is not None:
                moment = moment + torch.linalg.cross((R @ w.point.expand_as(f).unsqueeze(-1)).squeeze(-1), f)
            out = out + torch.cat([f, (R.transpose(-1, -2) @ moment.unsqueeze(-1)).squeeze(-1)], -1)
        return out

    torch.testing.assert_close(body.generalized_force(q, wrenches), world_moments(q, wrenches), atol=1e-12,
                               rtol=1e-12)
    torch.testing.assert_close(body.generalized_force(q[1], wrenches[1:2]), world_moments(q[1], wrenches[1:2]),
                               atol=1e-12, rtol=1e-12)
    assert body.generalized_force(q, []).shape == (5, 6) and not body.generalized_force(q, []).any()
    f, c = r(3).requires_grad_(), r(3).requires_grad_()  # the eager code keeps the wrenches' graph
    assert torch.autograd.gradcheck(lambda f, c: body.generalized_force(q, [tda.Wrench(0, f, point=c)]), (f, c))
    with pytest.warns(DeprecationWarning, match="spatial_wrench_row"):
        from torchdyn_arm.wrench import spatial_wrench_row
    row = spatial_wrench_row(quat.to_matrix(q[:, 3:]), wrenches[0], q)
    torch.testing.assert_close(row, world_moments(q, wrenches[:1]), atol=1e-12, rtol=1e-12)


def test_floating_base_generalized_force_equals_the_jacobian_transpose():
    """``Σ K_lᵀ Y_l`` of wrenches on the base and on arm links (torques, points off the COM, batched and shared
    forces) from the kernels' recursion against the Jacobian-transpose oracle; a prismatic arm joint too."""
    g = torch.Generator().manual_seed(7)
    for joint_types in (None, ["revolute", "prismatic"]):
        fb = floating_arm(g, joint_types=joint_types)
        q, _ = random_state(fb, g, (4,))
        r = lambda *s: torch.randn(*s, generator=g)
        wrenches = [tda.Wrench(0, r(4, 3), torque=r(3), point=r(3)), tda.Wrench(1, r(3), point=r(4, 3)),
                    tda.Wrench(2, r(4, 3), torque=r(4, 3))]
        want = FloatingJacobianForm(fb).generalized_force(q, wrenches)
        torch.testing.assert_close(fb.generalized_force(q, wrenches), want, atol=1e-12, rtol=1e-12)
        one = [tda.Wrench(2, r(3), torque=r(3), point=r(3))]  # unbatched
        torch.testing.assert_close(fb.generalized_force(q[0], one), FloatingJacobianForm(fb).generalized_force(
            q[0], one), atol=1e-12, rtol=1e-12)
    assert fb.generalized_force(q, []).shape == (4, fb.nv) and not fb.generalized_force(q, []).any()


def test_floating_base_bias_terms_equal_the_generic_double_vjp():
    """FloatingBaseChain's Hamel bias terms (the kernels' gradient and momentum, Ṁν by a double vjp of that
    momentum) against the Jacobian-form oracle's generic autograd version, broadcasting batch dims, and the
    gradient through both."""
    g = torch.Generator().manual_seed(6)
    fb = floating_arm(g, gravity=(0.3, -0.2, -9.81))
    q, v = random_state(fb, g, (4,))
    assert_equal_over_broadcasts(fb._bias_terms, FloatingJacobianForm(fb)._bias_terms, q, v)
    # gradients w.r.t. ν of the forward dynamics and of Ṁν, both versions, against central differences
    vg = v.clone().requires_grad_()
    w = torch.randn(4, fb.nv, generator=g)
    losses = [lambda vv: (fb.forward_dynamics(q, vv) * w).sum(),
              lambda vv: (fb._bias_terms(q, vv)[2] * w).sum(),
              lambda vv: (FloatingJacobianForm(fb)._bias_terms(q, vv)[2] * w).sum()]
    for loss in losses:
        (grad,) = torch.autograd.grad(loss(vg), vg)
        fd = torch.zeros_like(v)
        for i in range(v.shape[0]):
            for j in range(fb.nv):
                dv = torch.zeros_like(v)
                dv[i, j] = 1e-6
                fd[i, j] = (loss(v + dv) - loss(v - dv)) / 2e-6
        torch.testing.assert_close(grad, fd, atol=1e-7, rtol=1e-7)


def test_rigid_body_newton_euler_matches_generic_hamel_and_mujoco():
    g = torch.Generator().manual_seed(3)
    body = tda.RigidBody(2.0, J_BODY, gravity=(0.1, 0.2, -9.81))
    q, v = random_state(body, g, (6,))
    torch.testing.assert_close(FloatingSystem._hamel_bias(body, q, v), body._hamel_bias(q, v))
    m = mujoco.MjModel.from_xml_string(to_mjcf(body))
    d = mujoco.MjData(m)
    f, t, point = torch.randn(3, generator=g), torch.randn(3, generator=g), torch.randn(3, generator=g)
    acc = body.forward_dynamics(q, v, wrenches=[tda.Wrench(0, f, torque=t, point=point)])
    for i in range(6):
        d.qpos[:], d.qvel[:] = q[i].numpy(), v[i].numpy()
        # MuJoCo applies xfrc at the COM: move the force's point (body frame) into a world-frame torque
        arm = quat.rotate(q[i, 3:7], point)
        d.xfrc_applied[1, :3], d.xfrc_applied[1, 3:] = f.numpy(), (t + torch.linalg.cross(arm, f)).numpy()
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(acc[i].numpy(), d.qacc, atol=1e-12)


def test_batched_equals_loop():
    g = torch.Generator().manual_seed(4)
    fb = floating_arm(g)
    q, v = random_state(fb, g, (3, 2))
    M, a = fb.mass_matrix(q), fb.forward_dynamics(q, v)
    for i in range(3):
        for j in range(2):
            torch.testing.assert_close(M[i, j], fb.mass_matrix(q[i, j]))
            torch.testing.assert_close(a[i, j], fb.forward_dynamics(q[i, j], v[i, j]))


# -- the variational integrator on the group ---------------------------------------------------------------------


def test_torque_free_body_conserves_momentum_energy_and_unit_norm():
    """5000 steps: world angular momentum (the discrete Noether quantity) to solver tolerance, energy error
    bounded (no drift), |Q| = 1 to 1e-12 with no renormalization anywhere."""
    body = tda.RigidBody(2.0, J_BODY, gravity=(0.0, 0.0, 0.0))
    integ = tda.VariationalIntegrator(body, 0.01)
    q0 = torch.cat([torch.zeros(3), quat.normalize(torch.tensor([0.9, 0.1, -0.3, 0.2]))])
    qd0 = torch.tensor([0.1, -0.2, 0.3, 0.4, 2.0, -0.7])
    tr = integ.rollout(q0, qd0, steps=5000)
    assert bool(tr.converged.all())
    P, L = body.momentum_map(tr.q, tr.p)
    assert float((L - L[0]).abs().max()) < 1e-10 * float(L[0].norm())
    assert float((P - P[0]).abs().max()) < 1e-12
    # the torque-free discrete rigid body keeps its energy to rounding (measured 4.8e-12 J of 5.5 J over 5000 steps)
    E = body.energy(tr.q, tr.qd)
    assert float((E - E[0]).abs().max()) < 1e-10 * float(E[0])
    assert float((torch.linalg.vector_norm(tr.q[:, 3:7], dim=-1) - 1).abs().max()) < 1e-12


def test_dzhanibekov_intermediate_axis_flips_major_and_minor_stay():
    body = tda.RigidBody(1.0, [1.0, 2.0, 3.0], gravity=(0.0, 0.0, 0.0))
    integ = tda.VariationalIntegrator(body, 0.01)
    q0 = torch.cat([torch.zeros(3), quat.identity()]).expand(3, 7)
    w = torch.full((3, 3), 0.01) + 3.99 * torch.eye(3)  # row i spins about principal axis i, slightly off
    tr = integ.rollout(q0, torch.cat([torch.zeros(3, 3), w], dim=-1), steps=1500)
    spins = [tr.qd[i, :, 3 + i] for i in range(3)]
    assert float(spins[1].min()) < -3.5  # the intermediate axis turns over (and back)
    assert float(spins[0].min()) > 3.9 and float(spins[2].min()) > 3.9  # minor, major: stable


def test_falling_body_follows_the_parabola():
    body = tda.RigidBody(1.5, J_BODY)
    integ = tda.VariationalIntegrator(body, 0.02)
    q0 = torch.cat([torch.tensor([0.0, 1.0, 10.0]), quat.normalize(torch.tensor([1.0, 0.2, 0.0, -0.1]))])
    v0 = torch.tensor([1.0, -0.5, 4.0])
    tr = integ.rollout(q0, torch.cat([v0, torch.tensor([1.0, 0.5, -2.0])]), steps=200)
    t = tr.t[:, None]
    parabola = q0[:3] + v0 * t + 0.5 * body.gravity * t**2
    torch.testing.assert_close(tr.q[:, :3], parabola, atol=1e-10, rtol=0)


def test_floating_arm_under_joint_torques_keeps_total_momentum():
    """Internal torques move the arm and turn the base, but total linear and angular momentum stay fixed."""
    g = torch.Generator().manual_seed(5)
    fb = floating_arm(g, gravity=(0.0, 0.0, 0.0))
    integ = tda.VariationalIntegrator(fb, 0.01)
    q0, _ = random_state(fb, g)
    qd0 = torch.tensor([0.1, 0.0, -0.1, 0.2, -0.3, 0.5, 1.0, -1.0])
    tau = torch.tensor([[0.5, -0.3]]) * torch.sin(torch.linspace(0, 6, 150))[:, None]
    tr = integ.rollout(q0, qd0, tau=tau)
    assert bool(tr.converged.all())
    P, L = fb.momentum_map(tr.q, tr.p)
    assert float((P - P[0]).abs().max()) < 1e-11
    assert float((L - L[0]).abs().max()) < 1e-11
    assert float((tr.q[-1, 7:] - tr.q[0, 7:]).abs().max()) > 0.3  # the arm did move
    # the continuous momentum of M ν agrees to O(h²)
    Pc, Lc = fb.momentum_map(tr.q, (fb.mass_matrix(tr.q) @ tr.qd.unsqueeze(-1)).squeeze(-1))
    assert float((Lc - L).abs().max()) < 1e-2 * float(L[0].norm())


def test_tumbling_body_agrees_with_mujoco():
    """1 s of a tumbling body (with gravity) against MuJoCo RK4 at 1e-4 s: the VI at 1e-3 s is O(h²) off."""
    body = tda.RigidBody(2.0, J_BODY, gravity=(0.0, 0.0, -9.81))
    m = mujoco.MjModel.from_xml_string(to_mjcf(body, timestep=1e-4))
    d = mujoco.MjData(m)
    q0 = torch.cat([torch.tensor([0.1, 0.2, 1.0]), quat.normalize(torch.tensor([0.8, 0.3, -0.2, 0.1]))])
    qd0 = torch.tensor([0.5, 0.0, 2.0, 3.0, -1.0, 2.0])
    d.qpos[:], d.qvel[:] = q0.numpy(), qd0.numpy()
    for _ in range(10_000):
        mujoco.mj_step(m, d)
    tr = tda.VariationalIntegrator(body, 1e-3).rollout(q0, qd0, steps=1000)
    qT = tr.q[-1].numpy()
    np.testing.assert_allclose(qT[:3], d.qpos[:3], atol=1e-8)
    angle = float(quat.log(quat.multiply(quat.conjugate(tr.q[-1, 3:7]), torch.as_tensor(d.qpos[3:7]))).norm())
    assert angle < 1e-4
    np.testing.assert_allclose(tr.qd[-1].numpy(), d.qvel, atol=1e-3)


def test_integrator_interface_is_shared_and_validated():
    g = torch.Generator().manual_seed(6)
    fb = floating_arm(g)
    integ = tda.VariationalIntegrator(fb, 0.01)
    q, v = random_state(fb, g, (3,))
    p = integ.momentum(q, v)
    q1, p1 = integ.step(q, p, torch.randn(3, 2, generator=g))  # joint torques alone are accepted
    q1b, p1b = integ.step(q, p, torch.cat([torch.zeros(3, 6), torch.zeros(3, 2)], -1))
    assert q1.shape == (3, 9) and p1.shape == (3, 8) and q1b.shape == (3, 9)
    for i in range(3):  # batched = loop
        qi, pi = integ.step(q[i], p[i])
        qb, pb = integ.step(q, p)
        torch.testing.assert_close(qb[i], qi)
        torch.testing.assert_close(pb[i], pi)
    auto = tda.VariationalIntegrator(fb, 0.01, newton_jacobian="autograd").step(q, p)
    torch.testing.assert_close(auto[0], integ.step(q, p)[0], atol=1e-12, rtol=0)


def test_gradients_through_the_group_step_match_finite_differences():
    """Implicit gradients of a loss on the final attitude and velocity w.r.t. the initial angular velocity,
    the inertia and a body torque (through G(Q) and the quaternion midpoint) against central differences."""
    q0 = torch.cat([torch.zeros(3), quat.normalize(torch.tensor([0.9, 0.1, -0.3, 0.2]))])
    target = quat.normalize(torch.tensor([0.5, 0.5, 0.5, 0.5]))

    def loss(w, Jd, torque):
        body = tda.RigidBody(2.0, torch.diag(Jd), gravity=(0.0, 0.0, -9.81))
        integ = tda.VariationalIntegrator(body, 0.02)
        tau = torch.cat([torch.zeros(3), torque])
        tr = integ.rollout(q0, torch.cat([torch.tensor([0.0, 0.0, 1.0]), w]), tau=tau, steps=25)
        return (quat.multiply(quat.conjugate(target), tr.q[-1, 3:7])[1:] ** 2).sum() + (tr.qd[-1] ** 2).sum()

    # principal moments strictly inside the triangle inequality (1 + 2 = 3 is a flat body, refused once perturbed)
    x = [torch.tensor([1.0, 2.0, -0.5]), torch.tensor([1.5, 2.0, 3.0]), torch.tensor([0.3, -0.2, 0.1])]
    xs = [t.clone().requires_grad_(True) for t in x]
    grads = torch.autograd.grad(loss(*xs), xs)
    eps = 1e-6
    for k in range(3):
        for j in range(3):
            hi = [t.clone() for t in x]
            lo = [t.clone() for t in x]
            hi[k][j] += eps
            lo[k][j] -= eps
            fd = (loss(*hi) - loss(*lo)) / (2 * eps)
            assert abs(float(grads[k][j]) - float(fd)) < 1e-6 * (1 + abs(float(fd))), (k, j)


def test_gradient_through_floating_arm_rollout():
    g = torch.Generator().manual_seed(7)
    fb = floating_arm(g)
    q0, v0 = random_state(fb, g)

    def loss(tau):
        tr = tda.VariationalIntegrator(fb, 0.02).rollout(q0, v0, tau=tau, steps=5)
        return (tr.q[-1, 3:7] * torch.tensor([0.3, -0.2, 0.5, 0.1])).sum() + tr.qd[-1, 6:].pow(2).sum()

    tau = torch.tensor([0.4, -0.7], requires_grad=True)
    (grad,) = torch.autograd.grad(loss(tau), tau)
    for j in range(2):
        e = torch.zeros(2)
        e[j] = 1e-6
        fd = (loss(tau.detach() + e) - loss(tau.detach() - e)) / 2e-6
        assert abs(float(grad[j]) - float(fd)) < 1e-6 * (1 + abs(float(fd)))


# -- bad input ---------------------------------------------------------------------------------------------------


def test_bad_input_raises_clear_errors():
    body = tda.RigidBody(1.0, [1.0, 2.0, 3.0])
    integ = tda.VariationalIntegrator(body, 0.01)
    bad_q = torch.tensor([0.0, 0.0, 0.0, 1.0, 0.1, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"unit quaternion"):
        integ.rollout(bad_q, torch.zeros(6), steps=2)
    with pytest.raises(ValueError, match=r"q0 must have shape \(\.\.\., 7\)"):
        integ.rollout(torch.zeros(6), torch.zeros(6), steps=2)
    with pytest.raises(ValueError, match="positive definite"):
        tda.RigidBody(1.0, [[1.0, 0.0, 0.0], [0.0, -2.0, 0.0], [0.0, 0.0, 3.0]])
    with pytest.raises(ValueError, match="symmetric"):
        tda.RigidBody(1.0, [[1.0, 0.5, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0]])
    with pytest.raises(ValueError, match="mass must be positive"):
        tda.RigidBody(0.0, [1.0, 2.0, 3.0])
    g = torch.Generator().manual_seed(8)
    fb = floating_arm(g)
    q, v = random_state(fb, g)
    with pytest.raises(ValueError, match=r"tau must have shape \(\.\.\., 8 or 2\)"):
        fb.forward_dynamics(q, v, torch.zeros(3))
    with pytest.raises(ValueError, match=r"link must be an int in \[0, 2\]"):
        fb.generalized_force(q, [tda.Wrench(3, torch.zeros(3))])
    with pytest.raises(ValueError, match="RK4"):
        tda.RK4(body, 0.01)
    with pytest.raises(ValueError, match="SpatialChain"):
        tda.FloatingBaseChain(body, tda.double_pendulum())


def test_momentum_map_of_a_translating_spinning_body():
    """Closed form: P = m v, L = r × m v + R J ω."""
    body = tda.RigidBody(2.0, J_BODY)
    q = torch.cat([torch.tensor([1.0, 2.0, 3.0]), quat.exp(torch.tensor([0.3, -0.2, math.pi / 3]))])
    v = torch.tensor([0.5, -1.0, 2.0, 1.0, 2.0, 3.0])
    P, L = body.momentum_map(q, (body.mass_matrix(q) @ v.unsqueeze(-1)).squeeze(-1))
    R = quat.to_matrix(q[3:7])
    torch.testing.assert_close(P, 2.0 * v[:3])
    torch.testing.assert_close(L, torch.linalg.cross(q[:3], 2.0 * v[:3]) + R @ (torch.tensor(J_BODY) @ v[3:]))
