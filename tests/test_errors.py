"""Reliability: every bad input gets a ValueError naming it; no silent NaN; files and CLIs validated.

Property-based (hypothesis): random valid chains and states for physics identities, random corruptions of
one argument of every public call, of env arguments, CLI flags and files; then the regression cases of the
issue that asked for this (one per class).
"""

import json
import math
import re

import gymnasium as gym
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from torchdyn_arm.envs import ENV_ID

import torchdyn_arm as tda
from torchdyn_arm.testing import random_planar_chain, random_spatial_chain

SETTINGS = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def names_argument(exc: BaseException, name: str) -> bool:
    """The message names the argument as a word (``q`` is not found inside ``qd``)."""
    return re.search(rf"(?<![\w.\[]){re.escape(name)}(?![\w])", str(exc)) is not None


def chain_of(kind: str, n: int, seed: int):
    return random_planar_chain(n, seed) if kind == "planar" else random_spatial_chain(n, seed, damping=True)


chains = st.tuples(st.sampled_from(["planar", "spatial"]), st.integers(1, 4), st.integers(0, 10_000))


def states(n: int, seed: int, batch=(3,)):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(*batch, n, generator=g, dtype=torch.float64) for _ in range(3)]


# --------------------------------------------------------------------------------------------------------------
# physics identities on random valid chains and states


@SETTINGS
@given(chains)
def test_inverse_dynamics_inverts_forward_dynamics(c):
    chain = chain_of(*c)
    q, qd, tau = states(chain.num_dof, c[2])
    w = [tda.Wrench(chain.num_dof - 1, torch.randn(3, chain.dim, dtype=torch.float64))]
    qdd = chain.forward_dynamics(q, qd, tau, w)
    torch.testing.assert_close(chain.inverse_dynamics(q, qd, qdd, w), tau, atol=1e-9, rtol=1e-9)


@SETTINGS
@given(chains)
def test_mass_matrix_is_symmetric_positive_definite(c):
    chain = chain_of(*c)
    q, _, _ = states(chain.num_dof, c[2], batch=(5,))
    M = chain.mass_matrix(q)
    torch.testing.assert_close(M, M.transpose(-1, -2), atol=1e-12, rtol=0)
    assert bool((torch.linalg.eigvalsh(M)[..., 0] > 0).all())


@SETTINGS
@given(chains)
def test_energy_balance(c):
    """Along the flow, dE/dt = q̇ᵀ (τ - D q̇): the power of the torques minus the damping's dissipation."""
    chain = chain_of(*c)
    q, qd, tau = states(chain.num_dof, c[2])
    qdd = chain.forward_dynamics(q, qd, tau)
    _, dE = torch.func.jvp(lambda a, b: chain.energy(a, b), (q, qd), (qd, qdd))
    power = (qd * (tau - chain.damping * qd)).sum(-1)
    torch.testing.assert_close(dE, power, atol=1e-9, rtol=1e-9)


# --------------------------------------------------------------------------------------------------------------
# one corrupted argument of a public call -> ValueError naming it

CORRUPTIONS = ["nan", "inf", "last_dim", "float16", "int", "complex", "bool", "list", "batch"]


def corrupt(x: torch.Tensor, how: str):
    if how == "nan":
        y = x.clone()
        y.view(-1)[-1] = math.nan
        return y
    if how == "inf":
        y = x.clone()
        y.view(-1)[0] = -math.inf
        return y
    if how == "last_dim":
        return torch.cat([x, x[..., :1]], dim=-1)
    if how == "float16":
        return x.to(torch.float16)
    if how == "int":
        return x.to(torch.int64)
    if how == "complex":
        return x.to(torch.complex128)
    if how == "bool":
        return x > 0
    if how == "list":
        return "not a tensor"
    if how == "batch":  # a batch that does not broadcast with the others' (3,)
        return x[..., None, :].expand(*x.shape[:-1], 2, x.shape[-1]).reshape(2, -1, x.shape[-1])[:, :2]
    raise AssertionError(how)


def calls(chain):
    """(function, argument names) of the public calls on a fixed-base chain."""
    vi, rk = tda.VariationalIntegrator(chain, 0.01), tda.RK4(chain, 0.01)
    return [
        (chain.forward_kinematics, ["q"]), (chain.joint_positions, ["q"]), (chain.kinematic_jacobian, ["q"]),
        (chain.mass_matrix, ["q"]), (chain.gravity_forces, ["q"]), (chain.potential_energy, ["q"]),
        (chain.bias_forces, ["q", "qd"]), (chain.kinetic_energy, ["q", "qd"]), (chain.energy, ["q", "qd"]),
        (chain.forward_dynamics, ["q", "qd", "tau"]), (chain.inverse_dynamics, ["q", "qd", "qdd"]),
        (vi.step, ["q", "p", "tau"]), (vi.momentum, ["q", "qd"]), (vi.velocity, ["q", "p"]),
        (lambda q0, qd0, tau: vi.rollout(q0, qd0, tau, steps=2), ["q0", "qd0", "tau"]),
        (rk.step, ["q", "qd", "tau"]),
        (lambda q0, qd0, tau: rk.rollout(q0, qd0, tau, steps=2), ["q0", "qd0", "tau"]),
    ]


@SETTINGS
@given(chains, st.data())
def test_a_corrupted_argument_is_named(c, data):
    chain = chain_of(*c)
    fn, names = data.draw(st.sampled_from(calls(chain)))
    k = data.draw(st.integers(0, len(names) - 1))
    how = data.draw(st.sampled_from(CORRUPTIONS))
    args = states(chain.num_dof, c[2])[: len(names)]
    if names[0] in ("q", "q0") and how == "batch" and len(names) == 1:
        how = "nan"  # a single argument always broadcasts with itself
    args[k] = corrupt(args[k], how)
    with pytest.raises(ValueError) as err:
        fn(*args)
    assert names_argument(err.value, names[k]), (how, names[k], str(err.value))


def floating_system(kind: str, seed: int):
    body = tda.RigidBody(2.0, (0.2, 0.3, 0.4))
    return body if kind == "body" else tda.FloatingBaseChain(body, random_spatial_chain(2, seed))


@SETTINGS
@given(st.sampled_from(["body", "arm"]), st.integers(0, 1000), st.data())
def test_a_corrupted_argument_of_a_floating_system_is_named(kind, seed, data):
    fb = floating_system(kind, seed)
    g = torch.Generator().manual_seed(seed)
    Q = torch.randn(3, 4, generator=g, dtype=torch.float64)
    q = torch.cat([torch.randn(3, 3, generator=g, dtype=torch.float64), Q / Q.norm(dim=-1, keepdim=True),
                   torch.randn(3, fb.num_joints, generator=g, dtype=torch.float64)], -1)
    v, tau = (torch.randn(3, fb.nv, generator=g, dtype=torch.float64) for _ in range(2))
    vi = tda.VariationalIntegrator(fb, 0.01)
    fn, names = data.draw(st.sampled_from([(fb.forward_dynamics, ["q", "qd", "tau"]), (vi.step, ["q", "p", "tau"]),
                                           (fb.mass_matrix, ["q"]), (fb.momentum_map, ["q", "p"])]))
    k = data.draw(st.integers(0, len(names) - 1))
    how = data.draw(st.sampled_from(CORRUPTIONS if len(names) > 1 else CORRUPTIONS[:-1]))
    args = [q, v, tau][: len(names)]
    args[k] = corrupt(args[k], how)
    with pytest.raises(ValueError) as err:
        fn(*args)
    assert names_argument(err.value, names[k]), (how, names[k], str(err.value))


@SETTINGS
@given(chains, st.sampled_from(["nan", "inf", "last_dim", "complex", "bool", "list"]),  # float16: promoted
       st.sampled_from(["force", "point", "torque"]), st.booleans())
def test_a_corrupted_wrench_field_is_named(c, how, field, integrator):
    chain = chain_of(*c)
    q, qd, tau = states(chain.num_dof, c[2])
    d = chain.dim
    fields = dict(force=torch.ones(3, d), point=torch.zeros(d), torque=torch.ones(3, 3) if d == 3 else torch.ones(3))
    if how == "last_dim" and field == "torque" and d == 2:
        how = "nan"  # a planar torque has no trailing dim
    fields[field] = corrupt(fields[field], how)
    w = [tda.Wrench(0, fields["force"], fields["torque"], fields["point"])]
    fn = (lambda: tda.VariationalIntegrator(chain, 0.01).step(q, qd, tau, w)) if integrator else \
        (lambda: chain.forward_dynamics(q, qd, tau, w))
    with pytest.raises(ValueError, match=re.escape(f"wrenches[0].{field}")):
        fn()


@SETTINGS
@given(st.sampled_from(["link_bool", "link_range", "link_float", "not_wrench", "single"]))
def test_bad_wrench_objects(how):
    chain = random_planar_chain(2)
    q = torch.zeros(2)
    f = torch.ones(2)
    w = {"link_bool": [tda.Wrench(True, f)], "link_range": [tda.Wrench(2, f)], "link_float": [tda.Wrench(1.0, f)],
         "not_wrench": [(1, f)], "single": tda.Wrench(1, f)}[how]
    with pytest.raises(ValueError, match="wrenches"):
        chain.generalized_force(q, w)


# --------------------------------------------------------------------------------------------------------------
# numbers that configure things: bools, NaN, inf, negatives and strings are refused, by name

BAD_NUMBERS = [True, math.nan, math.inf, -1.0, "1", None, 1 + 2j]


@SETTINGS
@given(st.sampled_from(BAD_NUMBERS))
def test_bad_time_steps_and_step_counts(bad):
    chain = random_planar_chain(2)
    for make in (tda.VariationalIntegrator, tda.RK4):
        with pytest.raises(ValueError, match="dt"):
            make(chain, bad)
        if bad is not None:
            with pytest.raises(ValueError, match="steps"):
                make(chain, 0.01).rollout(torch.zeros(2), torch.zeros(2), steps=bad)


ENV_NUMBERS = {"torque_limit": 0, "ctrl_cost": 1, "energy_cost": 1, "hold_bonus": 1, "push_magnitude": 1,
               "push_rate": 1,
               "push_duration": 0, "dt": 0, "max_episode_steps": 0, "substeps": 0, "gravity": None}


@SETTINGS
@given(st.sampled_from(sorted(ENV_NUMBERS)), st.sampled_from(BAD_NUMBERS + [0, -5]), st.booleans())
def test_env_arguments_are_validated(name, bad, vector):
    lowest = ENV_NUMBERS[name]  # None: any finite real is valid
    if isinstance(bad, (int, float)) and not isinstance(bad, bool) and math.isfinite(bad):
        if lowest is None or bad > lowest or (bad == lowest and name in ("ctrl_cost", "energy_cost",
                                                                          "hold_bonus", "push_magnitude",
                                                                          "push_rate")):
            return  # a valid value
        if name in ("ctrl_cost", "energy_cost", "hold_bonus", "push_magnitude", "push_rate") and bad >= 0:
            return
    if name in ("torque_limit", "push_magnitude", "hold_bonus") and bad is None:
        return  # None: the actuation mode's default
    if name == "max_episode_steps" and not vector:
        return  # gym.make hands it to Gymnasium's TimeLimit wrapper, which validates it itself
    with pytest.raises(ValueError, match=name):
        if vector:
            gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", **{name: bad})
        else:
            gym.make(ENV_ID, **{name: bad})


@pytest.mark.parametrize("limits", [{"effort": 3.0}, {"lower": 0.0}, {"upper": (3.0, 0.05)}, {"velocity": 0.05},
                                    {"lower": (1.0, 2.0, 3.0)}, {"upper": float("nan")}, {"speed": 1.0}, "upper"])
@pytest.mark.parametrize("vector", [False, True])
def test_env_limits_are_validated(limits, vector):
    """The env's joint limits: position and velocity ones only (its effort limit is ``torque_limit``), of the
    right size, and leaving room for the task's start states."""
    with pytest.raises(ValueError, match="limits"):
        if vector:
            gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", limits=limits)
        else:
            gym.make(ENV_ID, limits=limits)
    with pytest.raises(ValueError, match="balance task's start"):
        gym.make(ENV_ID, task="balance", limits={"upper": 3.0})


@pytest.mark.parametrize("kw", [dict(lengths=(0.0, 1.0)), dict(lengths=(-1.0, 1.0)), dict(masses=(1.0, math.nan)),
                                dict(lengths=(1.0, 1.0, 1.0)), dict(com=(0.5,)), dict(gravity=True)])
def test_preset_arguments_are_named(kw):
    with pytest.raises(ValueError, match=next(iter(kw)).rstrip("s") if "lengths" not in kw else "lengths"):
        tda.double_pendulum(**kw)
    with pytest.raises(ValueError):
        gym.make(ENV_ID, **kw)


# --------------------------------------------------------------------------------------------------------------
# files


@SETTINGS
@given(st.one_of(st.binary(max_size=40), st.text(max_size=40).map(str.encode),
                 st.dictionaries(st.sampled_from(["type", "a", "mass", "inertia"]),
                                 st.one_of(st.integers(), st.text(max_size=5), st.lists(st.floats(), max_size=3)),
                                 max_size=4).map(lambda d: json.dumps(d).encode())))
def test_load_chain_names_the_file(tmp_path_factory, content):
    path = tmp_path_factory.mktemp("chains") / "chain.json"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=re.escape(str(path))):
        tda.load_chain(path)


def test_load_chain_missing_file_and_directory(tmp_path):
    for p in (tmp_path / "nope.json", tmp_path):
        with pytest.raises(ValueError, match=re.escape(str(p))):
            tda.load_chain(p)


GOOD_URDF = """<robot name="r">
  <link name="base"/>
  <link name="l1"><inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/>
  </inertial></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
  <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
</robot>"""


@SETTINGS
@given(st.sampled_from(["truncate", "attribute", "cycle", "garbage", "inertia"]), st.integers(5, 300))
def test_from_urdf_names_the_file(tmp_path_factory, how, cut):
    text = {"truncate": GOOD_URDF[:cut], "attribute": GOOD_URDF.replace('mass value="1"', 'mass value="heavy"'),
            "cycle": GOOD_URDF.replace("</robot>", '<joint name="j2" type="revolute"><parent link="l1"/><child '
                                                   'link="base"/><axis xyz="0 0 1"/></joint></robot>'),
            "garbage": "\x00\x01 not xml", "inertia": GOOD_URDF.replace('izz="0.1"', 'izz="0.5"')}[how]
    path = tmp_path_factory.mktemp("urdf") / "robot.urdf"
    path.write_text(text)
    with pytest.raises(ValueError, match=re.escape(str(path))):
        tda.SpatialChain.from_urdf(str(path))


def test_from_urdf_directory_and_good_file(tmp_path):
    with pytest.raises(ValueError, match="not a file"):
        tda.SpatialChain.from_urdf(str(tmp_path))
    path = tmp_path / "robot.urdf"
    path.write_text(GOOD_URDF)
    assert tda.SpatialChain.from_urdf(str(path)).num_dof == 1


@pytest.mark.parametrize("kw, match", [(dict(timestep=-0.01), "timestep"), (dict(timestep=True), "timestep"),
                                       (dict(integrator="Verlet"), "integrator")])
def test_to_mjcf_refuses_what_mujoco_would(kw, match):
    from torchdyn_arm.export import to_mjcf

    with pytest.raises(ValueError, match=match):
        to_mjcf(random_planar_chain(2), **kw)


def test_triangle_inequality_of_inertias():
    J = torch.diag(torch.tensor([0.1, 0.1, 0.5], dtype=torch.float64)).expand(2, 3, 3).clone()
    with pytest.raises(ValueError, match="triangle inequality"):
        tda.SpatialChain(axes=torch.eye(3)[:2], a=torch.zeros(2, 3), b=torch.ones(2, 3), mass=torch.ones(2),
                         inertia=J)
    with pytest.raises(ValueError, match="triangle inequality"):
        tda.RigidBody(1.0, (0.1, 0.1, 0.5))


# --------------------------------------------------------------------------------------------------------------
# fitting CLI


def write_motion(tmp_path, **kw):
    t = np.arange(300) * 0.01
    data = dict(t=t, q=np.zeros((300, 2)), tau=np.zeros((300, 2)))
    data.update(kw)
    path = tmp_path / "m.npz"
    np.savez(path, **data)
    return path


@pytest.mark.parametrize("flags, match", [
    (["--windows", "0"], "windows"), (["--windows", "20", "10"], "increasing"), (["--holdout", "-1"], "holdout"),
    (["--iters", "0"], "iters"), (["--substeps", "0"], "substeps"), (["--gravity", "nan"], "gravity"),
    (["--end-link", "x"], "--end-link needs --urdf"), (["--urdf", "nope.urdf"], "nope.urdf")])
def test_fit_cli_flags(tmp_path, flags, match):
    from train import fit_params

    with pytest.raises(SystemExit, match=match):
        fit_params.main(["--data", str(write_motion(tmp_path)), "--out", str(tmp_path / "p.json"), *flags])


def test_fit_cli_data_and_output(tmp_path):
    from train import fit_params

    bad = [(dict(q=np.zeros((300, 2)) + 1j), "real"), (dict(q=np.zeros((300, 0)), tau=np.zeros((300, 0))), "q")]
    for kw, match in bad:
        with pytest.raises(SystemExit, match=match):
            fit_params.main(["--data", str(write_motion(tmp_path, **kw)), "--out", str(tmp_path / "p.json")])
    with pytest.raises(SystemExit, match="does not exist"):  # before the fit, not after it
        fit_params.main(["--data", str(write_motion(tmp_path)), "--out", str(tmp_path / "no" / "p.json")])


# --------------------------------------------------------------------------------------------------------------
# regression cases and the no-silent-NaN promises


def test_nan_quaternion_is_refused():
    body = tda.RigidBody(1.0, (0.1, 0.2, 0.25))
    q = torch.tensor([0.0, 0, 0, math.nan, 0, 0, 0], dtype=torch.float64)
    with pytest.raises(ValueError, match="q"):
        body.forward_dynamics(q, torch.zeros(6))
    with pytest.raises(ValueError, match="q"):
        tda.VariationalIntegrator(body, 0.01).step(q, torch.zeros(6))
    with pytest.raises(ValueError, match="normalize"):
        tda.quaternion.normalize(q[3:7])


def test_rk4_flags_a_blown_up_rollout():
    chain = random_planar_chain(2)
    tr = tda.RK4(chain, 5.0).rollout(torch.tensor([3.0, -3.0]), torch.tensor([40.0, -40.0]), steps=30)
    finite = torch.isfinite(tr.q[1:]).all(-1) & torch.isfinite(tr.qd[1:]).all(-1)
    assert not bool(finite.all())  # it did blow up
    assert torch.equal(tr.converged, torch.cumprod(finite.to(torch.uint8), 0).bool())


def test_integrator_flags_instead_of_raising_on_its_own_blow_up():
    """A NaN the user passed is a ValueError; a sample the solver loses from finite inputs is flagged."""
    chain = random_planar_chain(2)
    vi = tda.VariationalIntegrator(chain, 0.5, on_failure="flag")
    q, qd = torch.tensor([[3.0, -3.0], [0.1, 0.0]]), torch.tensor([[80.0, -80.0], [0.0, 0.0]])
    tr = vi.rollout(q, qd, steps=5)
    assert not bool(tr.converged[0].all()) and bool(tr.converged[1].all())
    with pytest.raises(ValueError, match="qd0"):
        vi.rollout(q, qd.clone().fill_(math.nan), steps=5)


def test_mixed_dtypes_and_devices_are_named():
    chain = random_planar_chain(2)
    with pytest.raises(ValueError, match="qd must have the dtype of q"):
        chain.forward_dynamics(torch.zeros(2), torch.zeros(2, dtype=torch.float32))


def test_python_float_wrench_torque_runs_in_the_integrator():
    chain = random_planar_chain(2)
    w = [tda.Wrench(1, [1.0, 0.0], 0.5)]
    vi = tda.VariationalIntegrator(chain, 0.01)
    q1, _ = vi.step(torch.zeros(2), torch.zeros(2), None, w)
    ref = chain.forward_dynamics(torch.zeros(2), torch.zeros(2), None, w)
    assert torch.isfinite(q1).all() and torch.isfinite(ref).all()


def test_sb3_adapter_refuses_a_transposed_action_batch():
    from torchdyn_arm.envs.sb3 import SB3VecEnv

    env = SB3VecEnv(3, seed=0, compile=False)
    env.reset()
    with pytest.raises(ValueError, match=r"actions must have shape \(3, 2\)"):
        env.step(np.zeros((2, 3), dtype=np.float32))
    env.step(np.zeros((3, 2), dtype=np.float32))


def test_env_never_emits_nan_under_extreme_actions_and_pushes():
    env = gym.make(ENV_ID, push_magnitude=1e6, push_rate=5.0, compile=False)
    env.reset(seed=0)
    for _ in range(30):
        obs, r, term, trunc, info = env.step(np.array([1.0, -1.0], dtype=np.float32))
        assert np.isfinite(obs).all() and math.isfinite(r)
        if term or trunc:
            env.reset()
    for bad in (np.array([math.nan, 0.0]), np.zeros(3)):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)


def test_planar_torque_of_three_entries_is_refused():
    """A planar torque is one number per sample; a 3-vector beside unbatched states is not a batch of three."""
    chain = random_planar_chain(2)
    q = torch.zeros(2)
    with pytest.raises(ValueError, match=r"wrenches\[0\]\.torque of a planar chain"):
        chain.generalized_force(q, [tda.Wrench(1, torch.zeros(2), torque=torch.ones(3))])
    with pytest.raises(ValueError, match=r"wrenches\[0\]\.torque"):
        tda.VariationalIntegrator(chain, 0.01).step(q, q, None, [tda.Wrench(1, torch.zeros(2), torch.ones(3))])
    # one torque per sample of a batch of three still works, with a batched state or a batched force
    for qb, f in ((torch.zeros(3, 2), torch.zeros(2)), (q, torch.zeros(3, 2))):
        out = chain.generalized_force(qb, [tda.Wrench(1, f, torque=torch.tensor([1.0, 2.0, 3.0]))])
        assert out.shape == (3, 2)


def test_log_of_a_zero_quaternion_is_refused():
    with pytest.raises(ValueError, match="zero quaternion"):
        tda.quaternion.log(torch.tensor([[1.0, 0, 0, 0], [0.0, 0, 0, 0]]))
    with pytest.raises(ValueError, match="q must be finite"):
        tda.quaternion.log(torch.tensor([math.nan, 0, 0, 0]))


def test_to_urdf_of_a_planar_chain_is_its_embedding():
    """A planar chain exports as hinges about +z in the x-y plane; its re-import has the same dynamics in the
    plane (the gravity is not part of URDF: the planar chain's, embedded, is passed back)."""
    chain = random_planar_chain(3, seed=4)
    spatial = tda.SpatialChain.from_urdf(tda.to_urdf(chain), end_link="tip")
    spatial = tda.SpatialChain(spatial.axes, spatial.a, spatial.b, spatial.mass, spatial.inertia,
                               gravity=(*chain.gravity.tolist(), 0.0), base=spatial.base,
                               rotations=spatial.rotations, damping=spatial.damping)
    g = torch.Generator().manual_seed(0)
    q, qd = torch.randn(4, 3, generator=g), torch.randn(4, 3, generator=g)
    torch.testing.assert_close(spatial.mass_matrix(q), chain.mass_matrix(q), atol=1e-12, rtol=1e-12)
    torch.testing.assert_close(spatial.bias_forces(q, qd), chain.bias_forces(q, qd), atol=1e-12, rtol=1e-12)
    with pytest.raises(ValueError, match="chain must be a PlanarChain or SpatialChain"):
        tda.to_urdf(tda.RigidBody(1.0, (0.1, 0.2, 0.25)))


def test_env_names_a_non_numeric_action():
    env = gym.make(ENV_ID, compile=False)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be an array of real numbers"):
        env.step("left")


def test_npy_file_named_npz_is_named_as_such(tmp_path):
    path = tmp_path / "motion.npz"
    with open(path, "wb") as fh:
        np.save(fh, np.zeros((10, 2)))
    with pytest.raises(ValueError, match="is not an .npz archive"):
        tda.fitting.load_motion(path)
