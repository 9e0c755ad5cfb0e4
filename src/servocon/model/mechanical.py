"""Symbolic mechanical models ``M(q) q'' + k(q, q') = g(q, q') + B(q) u`` (eq. 1).

A :class:`MechanicalModel` holds the four sympy matrices of eq. (1) in named
coordinates ``q``, velocities ``v = q'``, inputs ``u`` and named parameters
with SI defaults.  It is built either directly from the matrices or, more
safely, from a Lagrangian description (kinetic energy, potential energy,
Rayleigh dissipation and the generalized forces of the inputs), from which the
matrices are derived, never typed in.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import sympy as sp

from servocon.exceptions import ModelError
from servocon.model.bounds import Bound, checked_bounds, parameter_value
from servocon.model.constraints import check_constraints_hold, checked_constraints
from servocon.model.energy import check_positive_kinetic_energy
from servocon.model.entries import as_matrix, as_symbols, check_model_matrices, checked_units
from servocon.symbolic.derivation import lagrange_terms
from servocon.symbolic.expressions import declared_symbols, parse_expression


def make_symbols(coordinates: Sequence[str]) -> tuple[list[sp.Symbol], list[sp.Symbol]]:
    """Return the coordinate symbols and their velocity symbols ``<name>_dot``.

    >>> q, v = make_symbols(["x1", "x2"])
    >>> v
    [x1_dot, x2_dot]
    """
    names = [str(c) for c in coordinates]
    return [sp.Symbol(n, real=True) for n in names], [sp.Symbol(f"{n}_dot", real=True) for n in names]


@dataclass(frozen=True)
class MechanicalModel:
    """The equations of motion ``M(q) v' + k(q, v) = g(q, v) + B(q) u`` (eq. 1).

    Attributes
    ----------
    coordinates, velocities, inputs:
        sympy Symbols of ``q``, ``v = q'`` and ``u``.
    mass_matrix:
        ``M(q)``, f x f, symmetric.
    dynamic_forces:
        ``k(q, v)``: centrifugal, Coriolis and gyroscopic terms (f x 1).
    applied_forces:
        ``g(q, v)``: springs, dampers, gravity (f x 1).
    input_matrix:
        ``B(q)``, the control distribution matrix (f x m); ``m < f`` underactuated, ``m = f`` fully actuated,
        ``m > f`` overactuated (:attr:`actuation`).
    parameters:
        default value (SI) of every parameter symbol, by symbol.
    nominal_configuration:
        a physically sensible configuration used as the starting guess when
        servocon searches for consistent states (e.g. a rope length > 0).
    parameter_bounds:
        the range of each parameter's values, by name (:class:`servocon.model.bounds.Bound`);
        a parameter without one must be a real, finite number.
    units:
        the unit of coordinates, inputs and parameters (and of outputs, where the problem's output names are
        given), name -> unit text such as ``"m"``, ``"rad"``, ``"N m"``, ``"kg m^2"`` (SI; ``"1"`` for
        dimensionless); a name that is missing has an unknown unit.  Velocities have the unit of their
        coordinate per second.
    limits, rate_limits, velocity_limits:
        actuator limits checked on every computed motion (:meth:`with_limits`).
    allocation:
        how the solves of an overactuated model choose its inputs by default (:meth:`with_allocation`).
    constraints, constraint_names:
        passive holonomic constraints ``c(q) = 0`` (``n_c x 1``) and the name of each one's reaction
        (:mod:`servocon.model.constraints`); the model has ``f = n - n_c`` degrees of freedom.
    reactions:
        the names of the inputs that are the constraints' reactions in the model that solves them (:meth:`augmented`).
    """

    name: str
    coordinates: tuple[sp.Symbol, ...]
    velocities: tuple[sp.Symbol, ...]
    inputs: tuple[sp.Symbol, ...]
    mass_matrix: sp.Matrix
    dynamic_forces: sp.Matrix
    applied_forces: sp.Matrix
    input_matrix: sp.Matrix
    parameters: Mapping[sp.Symbol, float] = field(default_factory=dict)
    nominal_configuration: tuple[float, ...] = ()
    description: str = ""
    # Physical validity conditions along the motion (servocon.model.conditions.Condition), checked after every solve.
    conditions: tuple = ()
    parameter_bounds: Mapping[str, Bound] = field(default_factory=dict)
    units: Mapping[str, str] = field(default_factory=dict)
    limits: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    rate_limits: Mapping[str, float] = field(default_factory=dict)
    velocity_limits: Mapping[str, float] = field(default_factory=dict)
    allocation: Mapping[str, Mapping] = field(default_factory=dict)
    constraints: sp.Matrix = field(default_factory=lambda: sp.zeros(0, 1))
    constraint_names: tuple[str, ...] = ()
    reactions: tuple[str, ...] = ()

    @classmethod
    def from_matrices(
        cls,
        coordinates: Sequence[str | sp.Symbol],
        inputs: Sequence[str | sp.Symbol],
        mass_matrix,
        dynamic_forces,
        applied_forces,
        input_matrix,
        parameters: Mapping[str | sp.Symbol, float] | None = None,
        velocities: Sequence[str | sp.Symbol] | None = None,
        nominal_configuration: Sequence[float] | None = None,
        name: str = "model",
        description: str = "",
        parameter_bounds: Mapping[str, object] | None = None,
        units: Mapping[str, str] | None = None,
        limits: Mapping[str, tuple[float, float]] | None = None,
        rate_limits: Mapping[str, float] | None = None,
        constraints=None,
    ) -> MechanicalModel:
        """Build a model from the matrices of eq. (1), validating them.

        Raises :class:`ModelError` for wrong shapes, a mass matrix
        that is not symmetric or depends on velocities, unknown symbols, or an
        input matrix that depends on velocities.  Any ``m >= 1`` is accepted: ``m = f`` (fully actuated)
        and ``m > f`` (overactuated) models are solved pointwise (:attr:`actuation`).  ``constraints``: passive
        holonomic constraints ``c(q) = 0`` (a list, or ``{reaction name: expression}``), checked to hold near
        the nominal configuration with independent gradients (:mod:`servocon.model.constraints`).
        """
        q = as_symbols(coordinates, "coordinates")
        f = len(q)
        if velocities is None:
            v = make_symbols([s.name for s in q])[1]
        else:
            v = as_symbols(velocities, "velocities")
        u = as_symbols(inputs, "inputs")
        m = len(u)
        if f == 0:
            raise ModelError("A model needs at least one coordinate.")
        if len(v) != f:
            raise ModelError(f"{len(v)} velocities given for {f} coordinates; give one velocity per coordinate.")
        if m == 0:
            raise ModelError("A model needs at least one input.")
        params = {as_symbols([k], "parameters")[0]: val for k, val in (parameters or {}).items()}
        bounds = checked_bounds([s.name for s in params], parameter_bounds)
        params = {s: parameter_value(name, s.name, val, bounds.get(s.name, Bound())) for s, val in params.items()}
        names_q, names_qv = declared_symbols(q, params), declared_symbols(q, v, params)
        M = as_matrix(mass_matrix, f, f, "M (mass matrix)", names_q)
        k = as_matrix(dynamic_forces, f, 1, "k (dynamic forces)", names_qv)
        g = as_matrix(applied_forces, f, 1, "g (applied forces)", names_qv)
        B = as_matrix(input_matrix, f, m, "B (input matrix)", names_q)

        check_model_matrices(M, k, g, B, q, v, params)
        taken = [s.name for s in (*q, *v, *u, *params)]
        c, c_names = checked_constraints(constraints, q, v, params, taken)
        if nominal_configuration is None:
            nominal = (0.0,) * f
        else:
            nominal = tuple(float(x) for x in nominal_configuration)
            if len(nominal) != f:
                raise ModelError(f"nominal_configuration has {len(nominal)} values; the model has {f} coordinates.")
        model = cls(
            name=name,
            coordinates=tuple(q),
            velocities=tuple(v),
            inputs=tuple(u),
            mass_matrix=M,
            dynamic_forces=k,
            applied_forces=g,
            input_matrix=B,
            parameters=params,
            nominal_configuration=nominal,
            description=description,
            parameter_bounds=bounds,
            units=checked_units(units),
            constraints=c,
            constraint_names=c_names,
        ).with_limits(limits, rate_limits)
        check_constraints_hold(model)
        return model

    @classmethod
    def from_lagrangian(
        cls,
        coordinates: Sequence[str | sp.Symbol],
        velocities: Sequence[str | sp.Symbol],
        inputs: Sequence[str | sp.Symbol],
        kinetic_energy,
        potential_energy=0,
        dissipation=0,
        input_forces=None,
        parameters: Mapping[str | sp.Symbol, float] | None = None,
        nominal_configuration: Sequence[float] | None = None,
        name: str = "model",
        description: str = "",
        parameter_bounds: Mapping[str, object] | None = None,
        units: Mapping[str, str] | None = None,
        limits: Mapping[str, tuple[float, float]] | None = None,
        rate_limits: Mapping[str, float] | None = None,
        constraints=None,
    ) -> MechanicalModel:
        """Derive eq. (1) from Lagrange's equations of the second kind.

        ``d/dt(dT/dv) - dT/dq + dV/dq + dD/dv = Q(q, u)`` with the kinetic
        energy ``T(q, v)`` (at most quadratic in ``v``), the potential energy
        ``V(q)``, Rayleigh's dissipation function ``D(q, v)`` and the
        generalized forces of the inputs ``Q = B(q) u`` (the coefficients of
        ``dq`` in the virtual work of the inputs).  Then

        * ``M = d^2 T / dv^2``,
        * ``k = d(dT/dv)/dq v - dT/dq``,
        * ``g = -dV/dq - dD/dv``,
        * ``B = dQ/du``, and ``Q`` must be linear in ``u``.

        The energies and forces may be sympy expressions or text (read by
        :mod:`servocon.symbolic.expressions`, never evaluated) in the names of the
        coordinates, velocities and parameters; ``input_forces`` also in the
        inputs.
        """
        q = as_symbols(coordinates, "coordinates")
        v = as_symbols(velocities, "velocities")
        u = as_symbols(inputs, "inputs")
        if len(q) != len(v):
            raise ModelError(f"{len(v)} velocities given for {len(q)} coordinates; give one velocity per coordinate.")
        p = as_symbols(list(parameters or {}), "parameters")
        names = declared_symbols(q, v, p)  # V may name velocities only to get the message below
        T = parse_expression(kinetic_energy, names, what="kinetic_energy")
        V = parse_expression(potential_energy, names, what="potential_energy")
        D = parse_expression(dissipation, names, what="dissipation")
        if set(v) & V.free_symbols:
            raise ModelError("The potential energy V may depend on the coordinates only, not on velocities.")
        if input_forces is None:
            raise ModelError("Give input_forces: the generalized forces Q = B(q) u of the inputs, one per coordinate.")
        Q = as_matrix(input_forces, len(q), 1, "input_forces", declared_symbols(q, v, u, p))
        M, k, g, B = lagrange_terms(T, V, D, Q, q, v, u)  # cached on disk: sympy's simplify is slow
        model = cls.from_matrices(
            coordinates=q,
            velocities=v,
            inputs=u,
            mass_matrix=M,
            dynamic_forces=k,
            applied_forces=g,
            input_matrix=B,
            parameters=parameters,
            nominal_configuration=nominal_configuration,
            name=name,
            description=description,
            parameter_bounds=parameter_bounds,
            units=units,
            limits=limits,
            rate_limits=rate_limits,
            constraints=constraints,
        )
        check_positive_kinetic_energy(model)
        return model

    @classmethod
    def from_mechanics(cls, method, inputs: Sequence, parameters: Mapping | None = None, **options) -> MechanicalModel:
        """The model of a ``sympy.physics.mechanics`` ``LagrangesMethod`` or ``KanesMethod`` whose equations
        have been formed (``form_lagranges_equations()`` / ``kanes_equations(...)``).

        The dynamicsymbols ``q(t)`` become the coordinates ``q``, their derivatives (and Kane's speeds ``u``,
        which must be ``q'``) the velocities ``q_dot``, and the ``inputs`` (dynamicsymbols or Symbols
        appearing linearly in the forcing) the inputs; see :mod:`servocon.model.mechanics`.  ``parameters`` maps
        the remaining symbols (or their names) to default values.  The other ``options`` are those of
        :meth:`from_matrices` (``nominal_configuration``, ``name``, ``description``, ``parameter_bounds``,
        ``units``, ``limits``, ``rate_limits``, ``constraints``).  Outputs written in dynamicsymbols are turned
        into the model's symbols by :func:`servocon.model.mechanics.plain_symbols`.
        """
        from servocon.model.mechanics import equations_of_motion

        eom = equations_of_motion(method, inputs)
        matrices = {k: getattr(eom, k) for k in ("coordinates", "velocities", "inputs", "mass_matrix")}
        matrices |= {k: getattr(eom, k) for k in ("dynamic_forces", "applied_forces", "input_matrix")}
        return cls.from_matrices(**matrices, parameters={str(k): v for k, v in (parameters or {}).items()}, **options)

    @property
    def n_coordinates(self) -> int:
        """``n``, the number of coordinates: the degrees of freedom ``f`` of a model without constraints."""
        return len(self.coordinates)

    @property
    def n_constraints(self) -> int:
        """``n_c``, the number of passive constraints ``c(q) = 0``."""
        return len(self.constraint_names)

    @property
    def n_degrees_of_freedom(self) -> int:
        """``f = n - n_c``, the degrees of freedom."""
        return self.n_coordinates - self.n_constraints

    @property
    def n_inputs(self) -> int:
        """The number of inputs: ``m`` (one per servo-constraint), and ``n_c`` more in an :meth:`augmented` model."""
        return len(self.inputs)

    @property
    def n_actuators(self) -> int:
        """``m``, the number of inputs that are not reactions of the constraints."""
        return self.n_inputs - len(self.reactions)

    @property
    def actuation(self) -> str:
        """``"underactuated"`` (m < f: m outputs, servo-constraints), ``"fully actuated"`` (m = f) or
        ``"overactuated"`` (m > f: f outputs, the inputs allocated); Table 1 of the paper."""
        m, f = self.n_actuators, self.n_degrees_of_freedom
        return "underactuated" if m < f else "fully actuated" if m == f else "overactuated"

    @property
    def n_outputs(self) -> int:
        """How many outputs a problem of this model prescribes: ``m`` when underactuated, else ``f`` (every
        degree of freedom is fixed by the outputs: the problem is fully specified)."""
        return min(self.n_actuators, self.n_degrees_of_freedom)

    @property
    def output_count(self) -> str:
        """How many outputs a problem needs, as its messages say it: ``m = 2`` (one per input) or ``f = 3``."""
        return f"m = {self.n_outputs}" if self.actuation == "underactuated" else f"f = {self.n_outputs}"

    def augmented(self) -> MechanicalModel:
        """The model that solves this one's constraints: the reactions ``lambda`` become inputs (named
        :attr:`constraint_names`) with the input matrix ``[B, -C^T]``, ``C = dc/dq``, so that
        ``M q'' + k + C^T lambda = g + B u`` is its eq. (1); the constraints stay, to be prescribed as
        servo-constraints ``c(q) = 0`` (:class:`servocon.ServoConstraintProblem` does it).  Itself when it has no
        constraints or is augmented already."""
        if not self.n_constraints or self.reactions:
            return self
        lam = [sp.Symbol(name, real=True) for name in self.constraint_names]
        B = self.input_matrix.row_join(-self.constraints.jacobian(self.coordinates).T)
        return dataclasses.replace(self, inputs=(*self.inputs, *lam), input_matrix=B, reactions=self.constraint_names)

    @property
    def outputs_rule(self) -> str:
        """Why a problem of this model needs :attr:`n_outputs` outputs, for the messages that refuse others."""
        if self.actuation == "underactuated":
            return "a servo-constraint problem needs exactly one output per input."
        return (
            f"({self.actuation}) give f = {self.n_degrees_of_freedom} independent outputs, which fix the configuration "
            f"(fewer would leave the motion open, more cannot all be prescribed)."
        )

    @property
    def coordinate_names(self) -> list[str]:
        return [s.name for s in self.coordinates]

    @property
    def input_names(self) -> list[str]:
        return [s.name for s in self.inputs]

    @property
    def parameter_names(self) -> list[str]:
        return [s.name for s in self.parameters]

    def parameter_values(self, overrides: Mapping[str, float] | None = None) -> dict[str, float]:
        """The defaults with ``overrides`` applied; unknown names, and values that are not real finite
        numbers within the parameter's bound (``parameter_bounds``), raise ModelError."""
        values = {s.name: v for s, v in self.parameters.items()}
        for key, value in (overrides or {}).items():
            if key not in values:
                valid = ", ".join(sorted(values)) or "(none)"
                raise ModelError(f"Model '{self.name}' has no parameter '{key}'. Valid parameters: {valid}.")
            values[key] = parameter_value(self.name, key, value, self.parameter_bounds.get(key, Bound()))
        return values

    def with_conditions(self, *conditions) -> MechanicalModel:
        """The same model declaring physical validity conditions (:class:`servocon.model.conditions.Condition`,
        ``expression > 0`` in q, v, u, the accelerations ``<coordinate>_ddot`` and the parameters) that every
        computed motion must satisfy; they replace the model's conditions."""
        from servocon.model.conditions import check_symbols

        check_symbols(self, conditions)
        return dataclasses.replace(self, conditions=tuple(conditions))

    def with_limits(self, limits=None, rate_limits=None, velocity_limits=None) -> MechanicalModel:
        """The same model with actuator limits (:mod:`servocon.model.limits`) added to its own: ``{input: (lo, hi)}``,
        ``{input: r}`` (``|du/dt| <= r``), ``{coordinate: r}`` (``|q'| <= r``); raises ModelError for unknown names,
        ``lo > hi`` and values that are not finite numbers."""
        from servocon.model.limits import checked_limits

        new = checked_limits(self.name, self.input_names, self.coordinate_names, limits, rate_limits, velocity_limits)
        merged = [{**a, **b} for a, b in zip((self.limits, self.rate_limits, self.velocity_limits), new, strict=True)]
        return dataclasses.replace(self, limits=merged[0], rate_limits=merged[1], velocity_limits=merged[2])

    def with_allocation(self, weights=None, bounds=None, preferred=None) -> MechanicalModel:
        """This overactuated model (``m > f``) whose solves without ``allocation=`` choose the inputs by
        :class:`servocon.Allocation` ``(weights, bounds, preferred)``, each by input name (checked by the solve)."""
        if self.actuation != "overactuated":
            m, f = self.n_actuators, self.n_degrees_of_freedom
            why = f"m = {m} inputs for f = {f} degrees of freedom: its inputs are unique"
            raise ModelError(f"Model '{self.name}' has {why}; an allocation is for an overactuated model (m > f).")
        given = {"weights": weights, "bounds": bounds, "preferred": preferred}
        return dataclasses.replace(self, allocation={k: dict(v) for k, v in given.items() if v is not None})

    def __repr__(self) -> str:
        return (
            f"MechanicalModel({self.name!r}, f={self.n_degrees_of_freedom}, m={self.n_actuators}, "
            f"coordinates={self.coordinate_names}, inputs={self.input_names})"
        )
