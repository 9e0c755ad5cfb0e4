"""The servo-constraint problem: a model, its outputs and their prescribed motion."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import cached_property

import numpy as np
import sympy as sp

from servocon.analysis.singularity import (
    RANK_RTOL,
    mass_matrix_rank,
    numerical_rank,
    scaled_input_matrix,
    scaled_output_jacobian,
)
from servocon.checks import check_keywords, integer, real, real_vector
from servocon.exceptions import ConvergenceError, ModelError, TrajectoryError
from servocon.model.bounds import check_finite_matrices, check_mass_matrix_scale
from servocon.model.mass import solve_mass_matrix
from servocon.model.mechanical import MechanicalModel
from servocon.model.trajectory import Trajectory
from servocon.problem import options_doc
from servocon.problem.compiled import CompiledProblem
from servocon.problem.constrained import hold_constraints, with_passive_constraints
from servocon.results.result import table_columns
from servocon.solvers.newton import gauss_newton
from servocon.symbolic.derivation import output_terms
from servocon.symbolic.expressions import declared_symbols, parse_matrix
from servocon.symbolic.graph import free_symbols, small_as_tree
from servocon.symbolic.memory import MemoryCache


def _default_end(trajectory: Trajectory) -> float:
    return trajectory.run_end  # see Trajectory.run_end


# Outputs larger than this written out as trees are differentiated by CasADi, not sympy (see outputs_are_small).
SYMBOLIC_OUTPUT_NODES = 5_000
# What a view of a problem's data (ServoConstraintProblem._with_data) takes from it besides the compiled functions.
_VIEW_FIELDS = ("model", "name", "default_formulation", "output_function", "output_names", "trajectory")
_VIEW_FIELDS += ("default_t_end", "parameters", "parameter_vector", "_plans")


class ServoConstraintProblem:
    """A model with ``m`` outputs ``y = Phi(q)`` that must follow ``y~(t)``.

    The servo-constraints at position, velocity and acceleration level are
    ``Phi(q) - y~ = 0`` (eq. 2), ``H v - y~' = 0`` (eq. 3) and
    ``H v' + h - y~'' = 0`` (eq. 4), with ``H = dPhi/dq`` and ``h = H' v``
    derived symbolically here.
    """

    def __init__(
        self,
        model: MechanicalModel,
        outputs: Sequence,
        trajectory: Trajectory,
        parameters: Mapping[str, float] | None = None,
        output_names: Sequence[str] | None = None,
        name: str | None = None,
        default_t_end: float | None = None,
        default_formulation: str = "auto",
        _compiled: CompiledProblem | None = None,
        _plans: dict | None = None,
    ):
        self.name = name or model.name
        m, f = model.n_actuators, model.n_degrees_of_freedom
        Phi = parse_matrix(outputs, declared_symbols(model.coordinates, model.parameters), what="outputs")
        if Phi.shape[1] != 1 and Phi.shape[0] == 1:
            Phi = Phi.T
        given = Phi.shape[0] * Phi.shape[1]
        # Passive constraints: the augmented model, outputs [Phi; c], trajectory [y~; 0] (servocon.problem.constrained).
        model, Phi, output_names, trajectory = with_passive_constraints(model, Phi, output_names, trajectory)
        self.model = model
        n = self.n_outputs  # one output per input; f (the whole configuration) when m >= f; and one per constraint
        if Phi.shape != (n, 1):
            raise ModelError(
                f"{given} outputs given for a model with m = {m} inputs and f = {f} "
                f"{'degrees of freedom' if model.n_constraints else 'coordinates'}; {model.outputs_rule}"
            )
        allowed = set(model.coordinates) | set(model.parameters)
        unknown = sorted(str(s) for s in free_symbols(Phi) - allowed)
        if unknown:
            raise ModelError(
                f"The outputs contain symbols {', '.join(unknown)} that are neither coordinates nor parameters; "
                f"outputs y = Phi(q) may depend on the coordinates and parameters only."
            )
        self.output_function = Phi
        self.output_names = list(output_names) if output_names else [f"y{i + 1}" for i in range(n)]
        if len(self.output_names) != n:
            raise ModelError(f"{len(self.output_names)} output names given for {n} outputs.")
        others = set(table_columns(model.coordinate_names, model.input_names, []))
        taken = [str(n) for i, n in enumerate(self.output_names) if str(n) in others or n in self.output_names[:i]]
        if taken:
            raise ModelError(
                f"Output names {', '.join(taken)} are taken (by a coordinate, a velocity, an input or another "
                f"output): a result's table would have two columns of that name. Name the outputs apart (e.g. "
                f"'y_{taken[0]}')."
            )
        if not isinstance(trajectory, Trajectory):
            raise TrajectoryError(f"trajectory must be a servocon Trajectory, got {type(trajectory).__name__}.")
        trajectory = trajectory.bind(self.output_names, model.parameter_values(parameters))
        if trajectory.n_outputs != n:
            raise TrajectoryError(
                f"The trajectory has {trajectory.n_outputs - len(model.reactions)} components; the problem has "
                f"{model.output_count} outputs."
            )
        self.trajectory = trajectory
        self.default_t_end = _default_end(trajectory)
        if default_t_end is not None:
            self.default_t_end = real("default_t_end", default_t_end, error=TrajectoryError)
            if not self.default_t_end > trajectory.t_start:
                raise TrajectoryError(
                    f"default_t_end = {default_t_end:g} s must be after the start of the trajectory, "
                    f"t0 = {trajectory.t_start:g} s."
                )
        self.default_formulation = default_formulation
        self._analysis = None
        self._starts: dict = {}
        self.parameters = model.parameter_values(parameters)
        self.parameter_vector = np.array([self.parameters[s.name] for s in model.parameters], dtype=float)
        self._compiled = _compiled
        # Prepared solves (servocon.routes.choose.prepare), shared with the problems derived by with_parameters and
        # with_trajectory: the same structure with other data.
        self._plans = {} if _plans is None else _plans
        # What solves build on this problem's own data (views at other smoothness, plans' views, checked options).
        self.data_cache = MemoryCache()
        self._check_configuration(np.array(model.nominal_configuration, dtype=float) if f else np.zeros(0))

    @cached_property
    def outputs_are_small(self) -> bool:
        """Whether sympy can differentiate the outputs: at most SYMBOLIC_OUTPUT_NODES nodes written out as trees
        (a robot's tool position is a graph whose tree is far larger)."""
        return small_as_tree(self.output_function, SYMBOLIC_OUTPUT_NODES)

    # Symbolic H and h, derived on first use (by the CasADi build only): problems made by with_parameters or
    # with_trajectory share the compiled functions and never need them (simplify was ~0.24 s of such a call).
    @cached_property
    def output_jacobian_symbolic(self) -> sp.Matrix:
        """``H = dPhi/dq`` (eq. 3)."""
        return output_terms(self.output_function, self.model.coordinates, self.model.velocities)[0]

    @cached_property
    def output_bias_symbolic(self) -> sp.Matrix:
        """``h = (H v)_q v`` (eq. 4)."""
        return output_terms(self.output_function, self.model.coordinates, self.model.velocities)[1]

    # -- construction helpers -------------------------------------------------
    def _replace(self, **changes) -> ServoConstraintProblem:
        """A new problem (checked as one) from this one's fields with ``changes``; it shares the compiled functions
        and plans."""
        arguments = {"model": self.model, "outputs": self.output_function, "trajectory": self.trajectory}
        arguments |= {"parameters": self.parameters, "output_names": self.output_names, "name": self.name}
        arguments |= {"default_t_end": self.default_t_end, "default_formulation": self.default_formulation}
        return ServoConstraintProblem(**(arguments | changes), _compiled=self.compiled, _plans=self._plans)

    def with_parameters(self, **overrides: float) -> ServoConstraintProblem:
        """The same problem with some parameter values changed (no recompilation)."""
        return self._replace(parameters={**self.parameters, **overrides})

    def with_trajectory(self, trajectory: Trajectory, default_t_end: float | None = None) -> ServoConstraintProblem:
        """The same problem with another prescribed motion."""
        return self._replace(trajectory=trajectory, default_t_end=default_t_end)

    def _with_data(self, parameters=None, trajectory=None, analysis=None) -> ServoConstraintProblem:
        """This problem with other parameter values (checked against the model's names and bounds) and/or
        another trajectory, made without the checks of a new problem at the nominal configuration (those of
        :meth:`with_parameters`): for many runs of one plan, whose every run checks its start and its motion;
        ``analysis``: that of its structure where the caller knows it.  The caches of its own data are its own."""
        view = object.__new__(ServoConstraintProblem)
        for name in _VIEW_FIELDS:
            setattr(view, name, getattr(self, name))
        view._compiled, view._analysis, view._starts, view.data_cache = self.compiled, analysis, {}, MemoryCache()
        if parameters:
            view.parameters = self.model.parameter_values({**self.parameters, **parameters})
            view.parameter_vector = np.array([view.parameters[s.name] for s in self.model.parameters], dtype=float)
            view.trajectory = view.trajectory.bind(view.output_names, view.parameters)
        if trajectory is not None:
            held = hold_constraints(trajectory, len(self.model.reactions))  # [y~; 0] of a constrained problem
            bound = held.bind(view.output_names, view.parameters) if isinstance(held, Trajectory) else None
            if bound is None or bound.n_outputs != self.n_outputs:
                return self._replace(trajectory=trajectory, parameters=view.parameters)  # its errors
            view.trajectory = bound
            view.default_t_end = _default_end(trajectory)
        return view

    def _with_smoothness(self, smoothness: int) -> ServoConstraintProblem:
        """This problem on its own maneuver at another smoothness, for a solve: it shares the compiled
        functions and the analysis (the same model and outputs on the same maneuver) and is kept per smoothness,
        so that repeated solves reuse its consistent start and compiled trajectory."""

        def build():
            # The same maneuver and data: the checks of a new problem would repeat this one's.
            view = self._with_data(trajectory=self.trajectory.with_smoothness(smoothness), analysis=self.analysis())
            view.default_t_end = self.default_t_end
            return self.trajectory, view  # the trajectory is kept so that its id is not reused

        return self.data_cache.get(("smoothness view", id(self.trajectory), smoothness), build)[1]

    @property
    def compiled(self) -> CompiledProblem:
        """The CasADi functions of the problem, built once on first use."""
        if self._compiled is None:
            if self.outputs_are_small:
                H, h = self.output_jacobian_symbolic, self.output_bias_symbolic
            else:
                H = h = None  # CasADi differentiates the outputs' graph
            self._compiled = CompiledProblem.build(self.model, self.output_function, H, h)
        return self._compiled

    # -- sizes -----------------------------------------------------------------
    @property
    def n_coordinates(self) -> int:
        return self.model.n_coordinates

    @property
    def n_inputs(self) -> int:
        return self.model.n_inputs

    @property
    def n_outputs(self) -> int:
        """The servo-constraints solved: the model's outputs, and ``c(q) = 0`` for each passive constraint."""
        return self.model.n_outputs + len(self.model.reactions)

    # -- numeric model -------------------------------------------------------------
    def _q(self, q) -> np.ndarray:
        q = real_vector(f"A configuration of '{self.name}'", q, None, flat=True)
        if q.shape != (self.n_coordinates,):
            raise ModelError(
                f"A configuration of '{self.name}' has {self.n_coordinates} values "
                f"({', '.join(self.model.coordinate_names)}); got {q.size}."
            )
        return q

    def _v(self, v) -> np.ndarray:
        v = real_vector(f"A velocity of '{self.name}'", v, None, flat=True)
        if v.shape != (self.n_coordinates,):
            raise ModelError(f"A velocity of '{self.name}' has {self.n_coordinates} values; got {v.size}.")
        return v

    def _dynamics(self, q, v=None):  # v: checked by _v, or None (at rest) for the terms that do not depend on it
        v = np.zeros(self.n_coordinates) if v is None else v
        M, k, g, B = self.compiled.dynamics(self._q(q), v, self.parameter_vector)
        return np.array(M), np.array(k).ravel(), np.array(g).ravel(), np.array(B)

    def _outputs(self, q, v=None):
        v = np.zeros(self.n_coordinates) if v is None else v
        Phi, H, h = self.compiled.outputs(self._q(q), v, self.parameter_vector)
        return np.array(Phi).ravel(), np.array(H), np.array(h).ravel()

    def mass_matrix(self, q) -> np.ndarray:
        """``M(q)`` of eq. (1)."""
        return self._dynamics(q)[0]

    def dynamic_forces(self, q, v) -> np.ndarray:
        """``k(q, v)`` of eq. (1): centrifugal, Coriolis and gyroscopic terms."""
        return self._dynamics(q, self._v(v))[1]

    def applied_forces(self, q, v) -> np.ndarray:
        """``g(q, v)`` of eq. (1): springs, dampers, gravity."""
        return self._dynamics(q, self._v(v))[2]

    def input_matrix(self, q) -> np.ndarray:
        """``B(q)`` of eq. (1)."""
        return self._dynamics(q)[3]

    def output(self, q) -> np.ndarray:
        """``y = Phi(q)``."""
        return self._outputs(q)[0]

    def output_jacobian(self, q) -> np.ndarray:
        """``H(q) = dPhi/dq`` of eq. (3)."""
        return self._outputs(q)[1]

    def output_bias(self, q, v) -> np.ndarray:
        """``h(q, v) = H' v`` of eq. (4)."""
        return self._outputs(q, self._v(v))[2]

    def decoupling_matrix(self, q) -> np.ndarray:
        """``Y(q) = H M^-1 B`` (eq. 9), m x m, as a numpy array."""
        q = self._q(q)
        M, _, _, B = self._dynamics(q)
        H = self.output_jacobian(q)
        return H @ solve_mass_matrix(self, M, B, q)

    # -- configurations --------------------------------------------------------
    def configuration_for_output(self, y, guess=None) -> np.ndarray:
        """A configuration ``q`` with ``Phi(q) = y``, nearest (Gauss-Newton) to ``guess``.

        ``guess`` defaults to the model's nominal configuration.
        """
        y = real_vector(f"The outputs y of '{self.name}'", y, self.n_outputs)
        q0 = self._q(self.model.nominal_configuration if guess is None else guess)
        outcome = gauss_newton(lambda q: self.output(q) - y, self.output_jacobian, q0)
        if not outcome.converged:
            raise ConvergenceError(
                f"No configuration of '{self.name}' has the outputs y = {y.tolist()} near q = {q0.tolist()} "
                f"(Gauss-Newton stopped after {outcome.iterations} iterations with residual "
                f"{outcome.residual_norm:.3e}). Check the trajectory's end points, or set the model's "
                f"nominal_configuration closer to the motion."
            )
        return outcome.x

    def _check_configuration(self, q: np.ndarray) -> None:
        """Numeric checks of M, B and H at the nominal configuration."""
        M, _, _, B = self._dynamics(q)
        H = self.output_jacobian(q)
        check_finite_matrices(self, {"M": M, "B": B, "H": H}, q)
        check_mass_matrix_scale(self, M, q, RANK_RTOL)
        # Ranks in inertia-scaled coordinates, with unit-size outputs and inputs (servocon.analysis.singularity): a
        # heavy and a light body, an angle and a length, a force and a torque do not look rank deficient.
        rank_M = mass_matrix_rank(M)
        if rank_M < self.n_coordinates:
            raise ModelError(
                f"The mass matrix M is singular at the nominal configuration q = {q.tolist()} "
                f"(rank {rank_M} < f = {self.n_coordinates}). Every coordinate needs inertia: "
                f"check the kinetic energy, the mass parameters, or choose a regular nominal configuration."
            )
        rank_B, count = numerical_rank(scaled_input_matrix(B, M), scale=1.0), self.model.output_count
        if rank_B < self.n_outputs:  # min(m, f): B drives every output direction
            raise ModelError(
                f"The input matrix B has rank {rank_B} < {count} at q = {q.tolist()}: some inputs act in the same "
                f"direction. Remove redundant inputs"
                + (", or drive every coordinate." if self.model.actuation != "underactuated" else ".")
            )
        rank_H = numerical_rank(scaled_output_jacobian(H, M), scale=1.0)
        if rank_H < self.n_outputs:
            raise ModelError(
                f"The output Jacobian H = dPhi/dq has rank {rank_H} < {count} at "
                f"q = {q.tolist()}: the outputs are not independent. Choose independent outputs."
            )

    # -- analysis and solution ---------------------------------------------------
    def analyze(self, **options):
        """Realization, index, flatness, internal dynamics (kept on disk): :func:`servocon.analysis.cached.analyze`."""
        from servocon.analysis.cached import analyze

        check_keywords("analyze", options, analyze)
        if options.get("max_level") is not None:
            # The index of DAE (11) is at most 2f + 1: the relative degree of an output of a mechanical system
            # is at most its state dimension 2f.
            integer("max_level", options["max_level"], 0, 2 * self.n_coordinates + 2)
        result = analyze(self, **options)
        if not options:
            self._analysis = result  # a cache: the problem itself (its trajectory included) stays as it is
        return result

    def analysis(self):
        """The result of :meth:`analyze` with default options, computed once."""
        if self._analysis is None:
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # warned once by analyze() when the user calls it
                self.analyze()
        return self._analysis

    def consistent_start(self, t0: float, index: int):
        """The consistent initial state at ``t0`` from rest
        (:func:`servocon.analysis.initial.consistent_initial_state`), computed once per ``t0`` and index: every
        solve that starts there shares it (its arrays are read-only)."""
        from servocon.analysis.initial import consistent_initial_state

        key = (real("t0", t0), integer("index", index, 0, 2 * self.n_coordinates + 2))
        if key not in self._starts:
            state = consistent_initial_state(self, t0, index)
            for array in (state.q, state.v, state.u, state.a, state.array_point):
                array.setflags(write=False)
            self._starts[key] = state
        return self._starts[key]

    def solve(self, **options):
        from servocon.routes.choose import solve

        return solve(self, **options)

    def prepare(self, **options):
        from servocon.routes.choose import prepare

        return prepare(self, **options)

    # help(problem.solve) shows the options of servocon.routes.choose.solve and their documentation, not **options.
    solve.__doc__ = options_doc.method_doc("solve", "States, velocities and feedforward inputs of this problem.")
    solve.__signature__ = options_doc.method_signature("solve")
    prepare.__doc__ = options_doc.method_doc("prepare", "A plan of the solve, built once and run with data.")
    prepare.__signature__ = options_doc.method_signature("prepare")

    def __repr__(self) -> str:
        return (
            f"ServoConstraintProblem({self.name!r}, f={self.n_coordinates}, m={self.n_inputs}, "
            f"outputs={self.output_names}, trajectory={self.trajectory!r})"
        )

    def _repr_html_(self) -> str:
        """Coordinates, inputs, outputs and parameters with their units, as HTML tables for Jupyter."""
        from servocon.results.display import problem_html

        return problem_html(self)
