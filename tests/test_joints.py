"""Joint models (damping, smoothed Coulomb friction, rotor inertia, limits) against independent references:
MuJoCo and Pinocchio (armature and damping), the closed form of a rotor sliding to rest under Coulomb friction,
the energy balance of a damped pendulum with friction, finite differences; URDF and MJCF round trips; errors."""

import math

import mujoco
import numpy as np
import pinocchio as pin
import pytest
import torch
from oracles import FloatingJacobianForm, JacobianForm

import torchdyn_arm as tda
from torchdyn_arm import algebra, structure
from torchdyn_arm.discrete import del_residual
from torchdyn_arm.export import to_mjcf, to_pinocchio
from torchdyn_arm.joints import friction_force


def with_joints(chain, seed=0, friction=True):
    """``chain`` with random damping, rotor inertia and (``friction``) Coulomb friction."""
    g = torch.Generator().manual_seed(seed)
    n = chain.num_dof
    chain.damping.copy_(0.1 * torch.rand(n, generator=g))
    chain.armature.copy_(0.01 + 0.05 * torch.rand(n, generator=g))
    if friction:
        chain.friction.copy_(0.05 + 0.2 * torch.rand(n, generator=g))
    return chain


def states(n, seed, batch=()):
    g = torch.Generator().manual_seed(seed)
    return tuple(torch.randn(*batch, n, generator=g) for _ in range(3))


def mujoco_forward(chain, q, qd, tau):
    m = mujoco.MjModel.from_xml_string(to_mjcf(chain))
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.ctrl[:] = q.numpy(), qd.numpy(), tau.numpy()
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return M, d.qacc.copy()


def assert_oracle_matches(chain, q, qd, tau, M, qacc):
    """The Jacobian-form oracle (tests/oracles.py; the chain's own calls run the recursive kernels) at one state:
    its mass matrix and accelerations equal the reference ``M`` and ``qacc`` too."""
    oracle = JacobianForm(chain)
    np.testing.assert_allclose(oracle.mass_matrix(q).numpy(), M, atol=1e-10)
    np.testing.assert_allclose(oracle.forward_dynamics(q, qd, tau).numpy(), qacc, atol=1e-10)


CHAINS = [("planar", 2), ("spatial", 1), ("spatial", 3), ("spatial", 7)]


def make_chain(kind, n, seed):
    if kind == "planar":
        return tda.testing.random_planar_chain(n, seed=seed)
    return tda.testing.random_spatial_chain(n, seed=seed)


@pytest.mark.parametrize("kind,n", CHAINS)
def test_armature_and_damping_match_mujoco(kind, n):
    """M + diag(armature) and the accelerations with damping: the chain (its kernels) and the Jacobian-form
    oracle."""
    chain = with_joints(make_chain(kind, n, seed=n), seed=n, friction=False)
    q, qd, tau = states(n, seed=10 + n)
    M, qacc = mujoco_forward(chain, q, qd, tau)
    np.testing.assert_allclose(chain.mass_matrix(q).numpy(), M, atol=1e-10)
    np.testing.assert_allclose(chain.forward_dynamics(q, qd, tau).numpy(), qacc, atol=1e-10)
    np.testing.assert_allclose(chain.inverse_dynamics(q, qd, torch.as_tensor(qacc)).numpy(), tau.numpy(), atol=1e-10)
    assert_oracle_matches(chain, q, qd, tau, M, qacc)


def test_armature_matches_pinocchio_crba_aba_rnea():
    chain = with_joints(tda.testing.random_spatial_chain(5, seed=4), seed=4, friction=False)
    chain.damping.zero_()  # Pinocchio's algorithms leave damping out
    model = to_pinocchio(chain)
    data = model.createData()
    q, qd, tau = states(5, seed=3)
    M = pin.crba(model, data, q.numpy())
    np.testing.assert_allclose(chain.mass_matrix(q).numpy(), np.triu(M) + np.triu(M, 1).T, atol=1e-10)
    np.testing.assert_allclose(chain.forward_dynamics(q, qd, tau).numpy(),
                               pin.aba(model, data, q.numpy(), qd.numpy(), tau.numpy()), atol=1e-10)
    np.testing.assert_allclose(chain.inverse_dynamics(q, qd, tau).numpy(),
                               pin.rnea(model, data, q.numpy(), qd.numpy(), tau.numpy()), atol=1e-10)


def floating_matches_mujoco(arm, seed):
    """A free base carrying the 3-joint ``arm`` at a random state: M and the accelerations under joint torques
    equal MuJoCo's (free joint + the arm's joints); returns the system and the state ``(fb, q, v, tau)``."""
    g = torch.Generator().manual_seed(seed)
    fb = tda.FloatingBaseChain(tda.RigidBody(2.0, [0.1, 0.2, 0.15]), arm)
    Q = torch.nn.functional.normalize(torch.randn(4, generator=g), dim=0)
    q = torch.cat([torch.randn(3, generator=g), Q, torch.randn(3, generator=g)])
    v, tau = torch.randn(9, generator=g), torch.randn(3, generator=g)
    M, qacc = mujoco_forward(fb, q, v, tau)
    np.testing.assert_allclose(fb.mass_matrix(q).numpy(), M, atol=1e-10)
    np.testing.assert_allclose(fb.forward_dynamics(q, v, tau).numpy(), qacc, atol=1e-9)
    return fb, q, v, tau


def test_floating_arm_rotor_inertia_and_damping_match_mujoco():
    floating_matches_mujoco(with_joints(tda.testing.random_spatial_chain(3, seed=7), seed=7, friction=False), 7)


def test_rk4_rollout_with_armature_and_damping_matches_mujoco():
    """The same integrator (RK4 at 1 ms) on both sides: the trajectories agree to rounding."""
    chain = with_joints(tda.testing.random_spatial_chain(3, seed=2), seed=2, friction=False)
    q0, qd0, tau = states(3, seed=5)
    dt, steps = 1e-3, 300
    m = mujoco.MjModel.from_xml_string(to_mjcf(chain, timestep=dt, integrator="RK4"))
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.ctrl[:] = q0.numpy(), qd0.numpy(), tau.numpy()
    ref = []
    for _ in range(steps):
        mujoco.mj_step(m, d)
        ref.append(d.qpos.copy())
    traj = tda.RK4(chain, dt).rollout(q0, qd0, tau, steps=steps)
    np.testing.assert_allclose(traj.q[1:].numpy(), np.array(ref), atol=1e-9)


# --------------------------------------------------------------------------------------------------------------
# Coulomb friction against closed forms


def rotor(friction, velocity, armature=0.02):
    """One link turning about its COM in the plane without gravity: ``I q̈ = -f tanh(q̇ / v_s)``."""
    return tda.PlanarChain([[0.0, 0.0]], [[0.3, 0.0]], [1.0], [0.05], gravity=(0.0, 0.0), friction=[friction],
                           friction_velocity=[velocity], armature=[armature])


def sliding_velocity(t, v0, f, vs, inertia):
    """The closed form of ``I v̇ = -f tanh(v / v_s)``: ``sinh(v / v_s) = sinh(v0 / v_s) exp(-f t / (I v_s))``."""
    return vs * np.arcsinh(np.sinh(v0 / vs) * np.exp(-f * t / (inertia * vs)))


def test_coulomb_friction_slides_a_rotor_to_rest_as_the_closed_form():
    f, vs, v0, T = 0.5, 0.05, 3.0, 0.6  # stops after I v0 / f = 0.42 s, then creeps on the tanh's scale
    chain = rotor(f, vs)
    inertia = 0.05 + 0.02
    q0, qd0 = torch.zeros(1), torch.full((1,), v0)
    t = lambda steps, h: np.arange(steps + 1) * h
    # RK4 (fourth order): close to the closed form at 1 ms
    rk = tda.RK4(chain, 1e-3).rollout(q0, qd0, steps=600)
    np.testing.assert_allclose(rk.qd[:, 0].numpy(), sliding_velocity(t(600, 1e-3), v0, f, vs, inertia), atol=1e-7)
    # the DEL step (second order): the error falls 4× per halving of h
    errors = []
    for h in (4e-3, 2e-3, 1e-3):
        steps = round(T / h)
        traj = tda.VariationalIntegrator(chain, h, compile=False).rollout(q0, qd0, steps=steps)
        errors.append(np.abs(traj.qd[:, 0].numpy() - sliding_velocity(t(steps, h), v0, f, vs, inertia)).max())
    assert errors[-1] < 2e-3, errors
    for coarse, fine in zip(errors, errors[1:], strict=False):
        assert 3.0 < coarse / fine < 5.0, errors
    # all the kinetic energy is dissipated
    assert rk.qd[-1, 0].abs() < 1e-3 and traj.qd[-1, 0].abs() < 1e-3


def test_energy_lost_equals_the_work_of_damping_and_friction():
    """A pendulum under gravity with damping, friction and rotor inertia: ``E(0) - E(T) = ∫ (b q̇² + f q̇ tanh(q̇ /
    v_s)) dt`` (RK4 at 0.5 ms, Simpson's rule on its samples)."""
    chain = tda.PlanarChain([[0.2, 0.0]], [[0.2, 0.0]], [1.0], [0.01], damping=[0.02], friction=[0.05],
                            friction_velocity=[0.1], armature=[0.005])
    h, steps = 5e-4, 4000
    traj = tda.RK4(chain, h).rollout(torch.tensor([1.0]), torch.tensor([2.0]), steps=steps)
    E = chain.energy(traj.q, traj.qd).numpy()
    v = traj.qd[:, 0].numpy()
    power = 0.02 * v * v + 0.05 * v * np.tanh(v / 0.1)
    work = h / 3 * (power[0] + power[-1] + 4 * power[1:-1:2].sum() + 2 * power[2:-1:2].sum())
    assert E[0] - E[-1] > 0.5 * E[0] - E.min()  # most of the energy is gone
    np.testing.assert_allclose(E[0] - E[-1], work, rtol=1e-9)
    assert (np.diff(E) <= 1e-12).all()  # dissipative at every step


def test_friction_force_is_dissipative_smooth_and_tends_to_dry_friction():
    v = torch.linspace(-5, 5, 1001)
    F = friction_force(torch.tensor(0.1), torch.tensor(0.3), torch.tensor(0.01), v)
    assert (F * v <= 0).all()
    fast = v.abs() > 0.2
    torch.testing.assert_close(F[fast], -0.1 * v[fast] - 0.3 * torch.sign(v[fast]))
    # the Dual version (the kernels) has the exact derivative
    x = algebra.Dual(v, (torch.ones_like(v),))
    Fd = friction_force(algebra.Dual(torch.tensor(0.1)), algebra.Dual(torch.tensor(0.3)),
                        algebra.Dual(torch.tensor(0.01)), x)
    torch.testing.assert_close(Fd.v, F)
    vv = v.clone().requires_grad_()
    dF, = torch.autograd.grad(friction_force(0.1, 0.3, 0.01, vv).sum(), vv)
    torch.testing.assert_close(Fd.tangent(0), dF)


def test_one_friction_velocity_serves_every_joint():
    base = tda.testing.random_spatial_chain(3, seed=2)
    kw = dict(axes=base.axes, a=base.a, b=base.b, mass=base.mass, inertia=base.inertia, friction=[0.2, 0.1, 0.3])
    one = tda.SpatialChain(**kw, friction_velocity=0.05)
    each = tda.SpatialChain(**kw, friction_velocity=[0.05, 0.05, 0.05])
    torch.testing.assert_close(one.friction_velocity, each.friction_velocity, atol=0, rtol=0)
    qd = torch.linspace(-0.2, 0.2, 9, dtype=torch.float64)[:, None].expand(9, 3)
    torch.testing.assert_close(one.joint_force(qd), each.joint_force(qd), atol=0, rtol=0)
    with pytest.raises(ValueError, match="friction_velocity"):
        tda.SpatialChain(**kw, friction_velocity=-0.05)


# --------------------------------------------------------------------------------------------------------------
# gradients through the DEL step with joint models


def test_del_rollout_gradients_wrt_friction_and_armature_match_finite_differences():
    def loss(friction, armature):
        chain = tda.testing.random_planar_chain(2, seed=3)
        chain = tda.PlanarChain(chain.a, chain.b, chain.mass, chain.inertia, damping=[0.05, 0.02],
                                friction=friction, friction_velocity=[0.2, 0.2], armature=armature)
        traj = tda.VariationalIntegrator(chain, 0.01).rollout(torch.tensor([0.5, -0.3]), torch.tensor([1.0, 2.0]),
                                                              torch.tensor([0.2, -0.1]), steps=40)
        return (traj.q[-1] ** 2).sum() + (traj.qd[-1] ** 2).sum()

    f = torch.tensor([0.1, 0.15], requires_grad=True)
    a = torch.tensor([0.02, 0.01], requires_grad=True)
    gf, ga = torch.autograd.grad(loss(f, a), (f, a))
    eps = 1e-6
    for x, g in ((f, gf), (a, ga)):
        for i in range(2):
            d = torch.zeros(2)
            d[i] = eps
            with torch.no_grad():
                up = loss(f + d, a) if x is f else loss(f, a + d)
                down = loss(f - d, a) if x is f else loss(f, a - d)
            np.testing.assert_allclose(g[i].item(), ((up - down) / (2 * eps)).item(), rtol=1e-5, atol=1e-8)


def test_make_learnable_keeps_joint_models_non_negative():
    chain = with_joints(tda.testing.random_planar_chain(2, seed=1), seed=1)
    before = chain.friction.clone(), chain.armature.clone()
    chain.make_learnable("friction", "armature")
    torch.testing.assert_close(chain.friction, before[0])
    torch.testing.assert_close(chain.armature, before[1])
    opt = torch.optim.SGD(chain.parameters(), lr=100.0)
    (chain.friction.sum() + chain.armature.sum()).backward()  # pushes both down hard
    opt.step()
    assert (chain.friction >= 0).all() and (chain.armature >= 0).all()
    assert (chain.friction < before[0]).all()


# --------------------------------------------------------------------------------------------------------------
# model data: limits, URDF and MJCF


def limited_chain():
    chain = tda.testing.random_spatial_chain(3, seed=6, damping=True)
    inf = math.inf
    return tda.SpatialChain(chain.axes, chain.a, chain.b, chain.mass, chain.inertia, base=chain.base,
                            rotations=chain.rotations, damping=chain.damping, friction=[0.1, 0.0, 0.3],
                            armature=[0.01, 0.02, 0.0],
                            limits={"lower": [-1.0, -inf, -2.0], "upper": [1.5, inf, 0.5],
                                    "velocity": [3.0, 4.0, inf], "effort": [10.0, inf, 5.0]})


def test_urdf_round_trip_keeps_damping_friction_and_limits():
    chain = limited_chain()
    back = tda.SpatialChain.from_urdf(tda.to_urdf(chain), end_link="tip")
    for name in ("damping", "friction"):
        torch.testing.assert_close(getattr(back, name), getattr(chain, name))
    for a, b in zip(back.limits, chain.limits, strict=True):
        torch.testing.assert_close(a, b)
    assert (back.armature == 0).all()  # URDF has no rotor inertia: pass it to from_urdf
    again = tda.SpatialChain.from_urdf(tda.to_urdf(chain), end_link="tip", armature=chain.armature)
    torch.testing.assert_close(again.mass_matrix(torch.ones(3)), chain.mass_matrix(torch.ones(3)))


def test_mjcf_carries_armature_frictionloss_and_limits():
    chain = limited_chain()
    m = mujoco.MjModel.from_xml_string(to_mjcf(chain))
    np.testing.assert_allclose(m.dof_armature, chain.armature.numpy())
    np.testing.assert_allclose(m.dof_frictionloss, chain.friction.numpy())
    np.testing.assert_allclose(m.dof_damping, chain.damping.numpy())
    np.testing.assert_array_equal(m.jnt_limited, [1, 0, 1])
    np.testing.assert_allclose(m.jnt_range[[0, 2]], [[-1.0, 1.5], [-2.0, 0.5]])
    np.testing.assert_array_equal(m.jnt_actfrclimited, [1, 0, 1])
    np.testing.assert_allclose(m.jnt_actfrcrange[[0, 2]], [[-10.0, 10.0], [-5.0, 5.0]])


def test_chain_from_inertial_parameters_keeps_the_templates_joint_models():
    from torchdyn_arm.identification import chain_from_parameters, inertial_parameters

    chain = limited_chain()
    back = chain_from_parameters(chain, inertial_parameters(chain))
    q, qd, _ = states(3, seed=1)
    torch.testing.assert_close(back.forward_dynamics(q, qd), chain.forward_dynamics(q, qd))
    torch.testing.assert_close(back.limits.effort, chain.limits.effort)


@pytest.mark.parametrize("kw,match", [
    ({"friction": [-0.1, 0.0]}, "friction must be non-negative"),
    ({"armature": [0.0, -1.0]}, "armature must be non-negative"),
    ({"friction_velocity": [0.0, 0.1]}, "friction_velocity must be positive"),
    ({"friction": [0.1]}, r"friction must have shape \(2,\)"),
    ({"limits": {"lower": [0.0, 1.0], "upper": [0.5, 0.5]}}, "limits.lower must not exceed limits.upper"),
    ({"limits": {"effort": [0.0, 1.0]}}, "limits.effort must be positive"),
    ({"limits": {"speed": [1.0, 1.0]}}, "limits must have fields among"),
    ({"limits": {"velocity": [1.0, 1.0, 1.0]}}, r"limits.velocity must have shape \(2,\)"),
])
def test_bad_joint_models_are_refused(kw, match):
    c = tda.testing.random_planar_chain(2, seed=0)
    with pytest.raises(ValueError, match=match):
        tda.PlanarChain(c.a, c.b, c.mass, c.inertia, **kw)


# --------------------------------------------------------------------------------------------------------------
# prismatic joints


def sliding_chain(kind, types, seed):
    """A random chain with the given joint types (and joint models), planar or spatial."""
    n = len(types)
    g = torch.Generator().manual_seed(seed)
    base = make_chain(kind, n, seed)
    keep = {k: getattr(base, k) for k in ("a", "b", "mass", "inertia", "base")}
    joints = dict(damping=0.1 * torch.rand(n, generator=g), armature=0.02 * torch.rand(n, generator=g),
                  joint_types=types)
    if kind == "planar":
        return tda.PlanarChain(**keep, axes=torch.randn(n, 2, generator=g), **joints)
    return tda.SpatialChain(base.axes, **keep, rotations=base.rotations, **joints)


MIXED = [("planar", ["revolute", "prismatic", "revolute"]), ("planar", ["prismatic", "prismatic"]),
         ("spatial", ["prismatic", "revolute", "revolute"]),
         ("spatial", ["revolute", "prismatic", "revolute", "prismatic", "revolute"])]


@pytest.mark.parametrize("kind,types", MIXED)
def test_prismatic_joints_match_mujoco_and_pinocchio(kind, types):
    """Chains mixing revolute and prismatic joints: poses, M, bias and accelerations against MuJoCo (slide
    joints) and Pinocchio (JointModelPrismaticUnaligned), for the chain (its kernels) and the Jacobian-form oracle."""
    chain = sliding_chain(kind, types, seed=len(types))
    n = chain.num_dof
    q, qd, tau = states(n, seed=20 + n)
    M, qacc = mujoco_forward(chain, q, qd, tau)
    np.testing.assert_allclose(chain.mass_matrix(q).numpy(), M, atol=1e-10)
    np.testing.assert_allclose(chain.forward_dynamics(q, qd, tau).numpy(), qacc, atol=1e-10)
    m = mujoco.MjModel.from_xml_string(to_mjcf(chain))
    d = mujoco.MjData(m)
    d.qpos[:] = q.numpy()
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(chain.joint_positions(q)[:-1].numpy()[:, : chain.dim], d.xpos[1:, : chain.dim],
                               atol=1e-12)
    np.testing.assert_allclose(chain.forward_kinematics(q)[0].numpy()[:, : chain.dim], d.xipos[1:, : chain.dim],
                               atol=1e-12)
    bare = sliding_chain(kind, types, seed=len(types))
    bare.damping.zero_()
    model = to_pinocchio(bare)
    data = model.createData()
    np.testing.assert_allclose(bare.bias_forces(q, qd).numpy(), pin.nonLinearEffects(model, data, q.numpy(),
                                                                                     qd.numpy()), atol=1e-10)
    np.testing.assert_allclose(bare.forward_dynamics(q, qd, tau).numpy(),
                               pin.aba(model, data, q.numpy(), qd.numpy(), tau.numpy()), atol=1e-10)
    assert structure.structure_of(chain, (), tau).prismatic == chain.prismatic
    assert_oracle_matches(chain, q, qd, tau, M, qacc)


@pytest.mark.parametrize("types", [["revolute", "prismatic", "revolute"], ["prismatic", "revolute", "revolute"]])
def test_floating_base_with_a_sliding_arm_matches_mujoco_and_steps_on_its_kernels(types):
    """A free base carrying a revolute-prismatic-revolute arm (and one that slides first: its momentum is taken
    about the base point, not the moving joint): M and the accelerations against MuJoCo's free joint with a
    slide, the Lagrangian gradient against autograd of the Jacobian-form Lagrangian, and the DEL step on the
    floating-base kernels (run eagerly) equal to the general adaptive solve."""
    fb, q, v, tau = floating_matches_mujoco(sliding_chain("spatial", types, seed=8), 8)
    assert structure.structure_of(fb).prismatic == tuple(t == "prismatic" for t in types)
    for got, want in zip(fb.lagrangian_gradient(q, v), FloatingJacobianForm(fb).lagrangian_gradient(q, v),
                         strict=True):
        torch.testing.assert_close(got, want, atol=1e-12, rtol=1e-12)
    qs, taus = torch.stack([q, q]), tau.expand(2, 3)
    general = tda.VariationalIntegrator(fb, 0.01, compile=False)
    fast = tda.VariationalIntegrator(fb, 0.01, compile=False, fast_iters=3)
    p = general.momentum(qs, torch.stack([v, 0.5 * v]))
    ref, (q1, p1, info) = general.step(qs, p, taus), fast.step(qs, p, taus, return_info=True)
    assert bool(info.converged.all())
    torch.testing.assert_close(q1, ref[0], atol=1e-12, rtol=0)
    torch.testing.assert_close(p1, ref[1], atol=1e-12, rtol=1e-12)
    full = torch.cat([torch.zeros(2, 6), taus], -1)  # joint torques as generalized forces [0, 0, τ]
    r, p_next = del_residual(FloatingJacobianForm(fb), qs, p, q1, 0.01, full)  # the oracle's DEL equations
    assert float(r.abs().max()) < 1e-11
    torch.testing.assert_close(p_next, p1, atol=1e-11, rtol=1e-11)


def test_prismatic_frame_jacobian_matches_pinocchio():
    chain = sliding_chain("spatial", ["revolute", "prismatic", "revolute"], seed=9)
    q, _, _ = states(3, seed=2)
    point = torch.tensor([0.05, 0.1, -0.2])
    model = to_pinocchio(chain)
    frame = model.addFrame(pin.Frame("point", 3, 0, pin.SE3(np.eye(3), (chain.a[2] + point).numpy()),
                                     pin.FrameType.OP_FRAME))
    data = model.createData()
    ref = pin.computeFrameJacobian(model, data, q.numpy(), frame, pin.LOCAL_WORLD_ALIGNED)
    np.testing.assert_allclose(chain.frame_jacobian(q, 2, point).numpy(), ref, atol=1e-12)


def test_del_step_of_a_sliding_chain_is_second_order_and_conserves_energy():
    """A planar crane-like chain (a slider carrying a pendulum) without damping: the DEL rollout's error against
    a fine RK4 falls 4× per halving of h, and its energy stays bounded."""
    chain = tda.PlanarChain([[0.0, 0.0], [0.0, -0.4]], [[0.0, 0.0], [0.0, -0.4]], [2.0, 0.5], [0.01, 0.02],
                            joint_types=["prismatic", "revolute"], axes=[[1.0, 0.0], [1.0, 0.0]])
    q0, qd0, T = torch.tensor([0.0, 1.0]), torch.tensor([0.5, 0.0]), 1.0
    fine = tda.RK4(chain, 5e-4).rollout(q0, qd0, steps=round(T / 5e-4)).q[-1]
    errors = []
    for h in (0.02, 0.01, 0.005):
        traj = tda.VariationalIntegrator(chain, h, compile=False).rollout(q0, qd0, steps=round(T / h))
        errors.append(float((traj.q[-1] - fine).abs().max()))
        E = chain.energy(traj.q, traj.qd)
        assert float((E - E[0]).abs().max()) < 2e-3 * float(E[0].abs() + 1)
    for coarse, small in zip(errors, errors[1:], strict=False):
        assert 3.0 < coarse / small < 5.0, errors


def test_urdf_round_trip_of_prismatic_joints():
    chain = sliding_chain("spatial", ["prismatic", "revolute", "prismatic"], seed=4)
    limited = tda.SpatialChain(chain.axes, chain.a, chain.b, chain.mass, chain.inertia, base=chain.base,
                               rotations=chain.rotations, joint_types=chain.joint_types,
                               limits={"lower": [-0.5, -math.inf, -0.2], "upper": [0.5, math.inf, 0.3],
                                       "effort": [50.0, 5.0, math.inf]})
    for src in (chain, limited):
        back = tda.SpatialChain.from_urdf(tda.to_urdf(src), end_link="tip")
        assert back.joint_types == src.joint_types
        for a, b in zip(back.limits, src.limits, strict=True):
            torch.testing.assert_close(a, b)
        q, qd, _ = states(3, seed=5)  # URDF has no rotor inertia: the same M without it
        torch.testing.assert_close(back.mass_matrix(q), src.mass_matrix(q) - torch.diag(src.armature))
        torch.testing.assert_close(back.gravity_forces(q), src.gravity_forces(q))


def test_bad_joint_types_are_refused():
    c = tda.testing.random_planar_chain(2, seed=0)
    with pytest.raises(ValueError, match=r"joint_types\[1\] must be one of \['revolute', 'prismatic'\]"):
        tda.PlanarChain(c.a, c.b, c.mass, c.inertia, joint_types=["revolute", "slider"])
    with pytest.raises(ValueError, match="joint_types must be a sequence of 2"):
        tda.PlanarChain(c.a, c.b, c.mass, c.inertia, joint_types="prismatic")
    with pytest.raises(ValueError, match=r"axes\[1\] must be non-zero"):
        tda.PlanarChain(c.a, c.b, c.mass, c.inertia, joint_types=["revolute", "prismatic"], axes=[[0, 0], [0, 0]])
