"""Recursive Newton-Euler of URDF trees (servocon.models.urdf.recursive) against Pinocchio, and the compiled loop
built on it: the same equations of motion as the matrices, a step expression that grows linearly with the
joints, and the virtual machine, machine code (with the flags of large functions) and background code bitwise equal."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip(
    "yourdfpy", reason="servocon.models.urdf reads URDF files with yourdfpy (pip install 'servocon[robotics]')"
)
pin = pytest.importorskip("pinocchio", reason="the cross-check needs Pinocchio (pip install 'servocon[robotics]')")

from servocon import RestToRest  # noqa: E402
from servocon.models.urdf import from_urdf, read_tree  # noqa: E402
from servocon.models.urdf.recursive import tree_inverse_dynamics  # noqa: E402
from servocon.symbolic import background, jit  # noqa: E402
from test_background_compile import COMPILE_TIMEOUT, _same_bits, fresh_cache  # noqa: E402, F401
from test_urdf import ROBOTS, SPATIAL, _chain, _close, _pinocchio_order, _pinocchio_state  # noqa: E402

GRAVITY = (0.0, 0.0, -9.81)  # Pinocchio's default
POINTS = 20
# The tool frame of the chain with a mass: a fixed joint whose child link weighs (merged into its parent).
MASSIVE_TOOL = (
    '<link name="tool0"><inertial><origin xyz="0.05 0.02 -0.1" rpy="0.3 0.1 0"/><mass value="0.4"/>'
    '<inertia ixx="0.003" ixy="0.0002" ixz="0" iyy="0.004" iyz="-0.0001" izz="0.002"/></inertial></link>'
)


@pytest.fixture(scope="module")
def robots(tmp_path_factory):
    folder = tmp_path_factory.mktemp("recursive")
    (folder / "spatial.urdf").write_text(SPATIAL)
    (folder / "chain5.urdf").write_text(_chain(5).replace('<link name="tool0"/>', MASSIVE_TOOL))
    return {
        "arm6": ROBOTS / "arm6.urdf",
        "cartpole": ROBOTS / "cartpole.urdf",  # prismatic and continuous
        "spatial": folder / "spatial.urdf",  # rpy origins, an unaligned axis, prismatic, continuous, rotated inertia
        "chain5 with a massive tool": folder / "chain5.urdf",
    }


@pytest.mark.parametrize("robot", ["arm6", "cartpole", "spatial", "chain5 with a massive tool"])
def test_recursive_newton_euler_agrees_with_pinocchios_rnea_and_crba(robot, robots):
    """``M a + k - Q_gravity`` against ``pin.rnea`` and ``M`` (zero gravity, v = 0, unit accelerations) against
    ``pin.crba``, at random states: an independent implementation of the same rigid-body dynamics."""
    path = robots[robot]
    tree = read_tree(path)
    names = [j.name for j in tree.moving_joints]
    n = len(names)
    inverse_dynamics = tree_inverse_dynamics(tree, names, GRAVITY)
    inertia = tree_inverse_dynamics(tree, names, (0.0, 0.0, 0.0))
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    order = _pinocchio_order(model, names)
    rng = np.random.default_rng(27)
    for _ in range(POINTS):
        q, v, a = rng.uniform(-1.5, 1.5, (3, n))
        q_pin, v_pin = _pinocchio_state(model, names, q, v)
        a_pin = np.zeros(model.nv)
        a_pin[order] = a
        _close(np.array(inverse_dynamics(q, v, a)).ravel(), pin.rnea(model, data, q_pin, v_pin, a_pin)[order])
        M_pin = pin.crba(model, data, q_pin)
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T  # Pinocchio fills the upper triangle
        M = np.column_stack([np.array(inertia(q, np.zeros(n), e)).ravel() for e in np.eye(n)])
        _close(M, M_pin[np.ix_(order, order)])


def _chain_problem(tmp_path, n: int):
    path = tmp_path / f"chain{n}.urdf"
    path.write_text(_chain(n))
    outputs = [f"j{i}" for i in range(1, n + 1) if i != 2]
    return from_urdf(
        path,
        passive=["j2"],
        springs={"j2": (20.0, 0.1)},
        dampers={"j2": 0.5},
        outputs=outputs,
        trajectory=RestToRest([0.0] * (n - 1), [0.3] * (n - 1), 2.0),
    )


def test_the_compiled_inverse_dynamics_is_the_models_equation_of_motion(tmp_path):
    """``inverse_dynamics(q, v, a, p)`` equals ``M a + k - g`` of the model's matrices (springs and dampers
    included) and ``mass_times(q, x)`` equals ``M x``, at random states and parameter values: the recursion
    and the sums over the links' Jacobians (servocon.models.urdf.dynamics) are two formulations."""
    problem = _chain_problem(tmp_path, 4)
    compiled = problem.compiled
    rng = np.random.default_rng(5)
    for _ in range(POINTS):
        q, v, a, x = rng.uniform(-1.5, 1.5, (4, 4))
        p = rng.uniform(0.1, 30.0, problem.parameter_vector.size)
        M, k, g, _ = (np.array(value) for value in compiled.dynamics(q, v, p))
        _close(np.array(compiled.inverse_dynamics(q, v, a, p)).ravel(), M @ a + k.ravel() - g.ravel())
        _close(np.array(compiled.mass_times(q, x)).ravel(), M @ x)


def test_the_equations_of_motion_grow_linearly_with_the_joints(tmp_path):
    """Inlined into one expression (as the step residual holds it), the recursion's operations double with
    the joints (6 -> 12: at most 2.2x), where those of the matrices triple (the ratio asserted, so that the
    measure tells the two apart)."""
    operations, matrices = {}, {}
    for n in (6, 12):
        compiled = _chain_problem(tmp_path, n).compiled
        operations[n] = compiled.inverse_dynamics.expand().n_instructions()
        matrices[n] = compiled.dynamics.n_instructions()
    assert operations[12] / operations[6] <= 2.2, operations
    assert matrices[12] / matrices[6] >= 2.8, matrices
    assert operations[12] < matrices[12] / 3, (operations, matrices)


@pytest.mark.usefixtures("fresh_cache")  # an empty cache (test_background_compile): a compile really happens
def test_a_urdf_robots_loop_agrees_bitwise_in_the_virtual_machine_large_function_machine_code_and_background(
    tmp_path, monkeypatch
):
    """The compiled loop of a URDF chain (recursive Newton-Euler inlined) run by CasADi's virtual machine, by
    machine code compiled with the flags of large functions (-Og; here forced for a small one) and its long
    functions cut into pieces (servocon.symbolic.split_compile; here pieces of 50 statements) and by code
    compiled in the background gives the same bits of q, v, u: -ffp-contract=off keeps every operation's
    rounding at any optimisation level, and the pieces compute as the whole function does."""
    monkeypatch.setattr(jit, "FLAG_LEVELS", ((0, "-Og"),))
    monkeypatch.setattr(jit, "SPLIT_LINES", 50)
    monkeypatch.setattr(jit, "SPLIT_LONGER", 0)
    problem = _chain_problem(tmp_path, 2)
    options = {"method": "euler", "t_end": 0.3, "verify": False}
    plan = problem.prepare(compiled=True, **options)
    block = next(iter(plan._loops.values())).block  # the virtual machine's, whose size chooses the flags
    assert jit.exact_flags(block)[0] == "-Og" and "-ffp-contract=off" in jit.exact_flags(block)
    virtual = plan.run()
    assert virtual.provenance["loop"] == "CasADi virtual machine"
    machine = problem.solve(compiled="jit", **options)
    assert machine.provenance["loop"] == "machine code" and _same_bits(virtual, machine)
    monkeypatch.setenv("SERVOCON_CACHE", str(Path(os.environ["SERVOCON_CACHE"]).parent / "background"))
    monkeypatch.setattr("servocon.solvers.compiled._MEMORY", {})
    fresh = _chain_problem(tmp_path, 2)
    for _ in range(2):  # the block's second run starts its compile
        assert _same_bits(virtual, fresh.solve(compiled="auto", **options))
    assert background.wait(COMPILE_TIMEOUT)
    later = fresh.solve(compiled="auto", **options)
    assert later.provenance["loop"] == "machine code" and "background" in later.provenance["loop_reason"]
    assert _same_bits(virtual, later)
