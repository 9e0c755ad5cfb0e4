"""The compiled route: fixed-step BDF-k in compiled blocks of steps (:mod:`servocon.solvers.compiled`).

The plan builds the formulation and its block once, for the structure of the problem; parameter values, the
maneuver, the step, the start and the scales are inputs of the block, so a run with new data compiles
nothing.  A block is built again only when the structure changes, and the provenance says when and why:
another partition, another trajectory kind or smoothness, or a static-LU row order that does not serve the
new data (its growth factor exceeds ``MAX_GROWTH``).  A step that fails in the block is re-run by the
fallback plan (the Python loop), which reports where and why.
"""

from __future__ import annotations

import time
import warnings

import casadi as ca
import numpy as np

from servocon.analysis.initial import at_rest
from servocon.analysis.singularity import check_start
from servocon.exceptions import ServoconWarning
from servocon.formulations.base import exogenous_function
from servocon.model.conditions import compiled_conditions
from servocon.results.progress import time_bar
from servocon.routes.base import Plan, needed_rank
from servocon.routes.many import THREADS, run_many_compiled
from servocon.routes.stepping import FormulationCache, finish, warn_high_index
from servocon.solvers import compiled as blocks
from servocon.solvers import compiled_auto
from servocon.solvers.base import SolverOutput, SolverStats
from servocon.solvers.bdf import BDF, bdf_coefficients
from servocon.solvers.compiled_step import StepEquations, history_depth
from servocon.solvers.static_lu import MAX_GROWTH, growth_factor
from servocon.symbolic import background
from servocon.symbolic.jit import compiler_available

# Steps from which compiling to machine code pays off by default (benchmarks/results.md).
JIT_MIN_STEPS = 200_000
# Seconds of compiling a block per byte of its serialized virtual-machine form: the crane's block (1.26 MB)
# compiles in 5.5-6.8 s of processor time at -O3 with its calls bound locally (jit.LOCAL_CALLS; 3.4-4.4 s
# without), gcc alone, on the 2-core benchmark machine.
COMPILE_SECONDS_PER_BYTE = 4.8e-6
# Data sets whose setup (start, scales, history) a plan keeps.
KEPT_SETUPS = 8


class CompiledPlan(Plan):
    """Fixed-step BDF-k in compiled blocks; ``fallback``: the plan that re-runs a failed or off-grid solve."""

    route = "compiled"
    rest_starts = True

    def __init__(self, problem, analysis, options, fallback: Plan):
        super().__init__(problem, analysis, options)
        self.method = options.method or "euler"
        self.order = 1 if self.method == "euler" else int(self.method[3:])
        self.depth = history_depth(self.order)
        self.fallback = fallback
        # compiled=True: CasADi's virtual machine; "jit": machine code; "auto" (or None): machine code where it
        # is cached or pays before the run, else the virtual machine while it is compiled in the background.
        self.jit = True if options.compiled == "jit" else "auto" if options.compiled in (None, "auto") else False
        self.formulations = FormulationCache(problem, analysis, options.formulation, options.partition)
        self._equations: dict = {}  # partition -> (StepEquations, step Jacobian)
        self._loops: dict = {}  # (partition, trajectory structure) -> CompiledLoop
        self._setups: dict = {}  # (problem, t0, t_end) -> what _setup computed for those data
        self._runs: dict = {}  # id of a virtual-machine block -> runs of it by this plan
        self.last_block = None  # what the last run did with its block, for the provenance
        # Build the block for the prepared data now: runs then only fill in data.
        solved, _ = self._smoothness(problem)
        self.problem_trajectory_structure = solved.trajectory.structure
        self._setup(solved, None, *self.time_span(solved))

    # -- structure ------------------------------------------------------------------------------------
    def _step_equations(self, form):
        key = form.actuated
        if key not in self._equations:
            template = form.template
            eq = StepEquations.build(
                template.residual, template.n, template.n_exogenous, template.n_parameters, self.order, self.depth
            )
            self._equations[key] = (eq, _step_jacobian(template))
        return self._equations[key]

    def _loop(self, form, trajectory, eq, pivots, scaled_jacobian, steps: int):
        """The block of this structure, built on first use or when its row order does not serve these data."""
        key = (form.actuated, trajectory.structure)
        loop = self._loops.get(key)
        if loop is not None and not loop.machine_code and loop.pending is not None:
            machine = compiled_auto.upgraded(loop, start=False)  # compiled in the background since the last run
            if machine is not None:
                self._loops[key] = loop = machine
        if loop is not None:
            if loop.pivots is None or loop.pivots == pivots:
                return loop, "reused"
            growth = growth_factor(scaled_jacobian, loop.pivots)
            if growth <= MAX_GROWTH:
                return loop, "reused"
            why = (
                f"rebuilt: the static-LU row order {list(loop.pivots)} has growth factor {growth:.1e} > "
                f"{MAX_GROWTH:.0e} on these data; new row order {list(pivots)}"
            )
        else:
            why = "built for this structure (formulation, partition, trajectory kind and smoothness)"
        jit = self.jit
        if jit == "auto" and steps >= JIT_MIN_STEPS:
            jit = True  # the run's virtual-machine time would exceed the compile's
        exogenous = trajectory.symbolic_template(2)  # (t, trajectory data) -> w, or None: w given
        n_trajectory = exogenous.size1_in(1) if exogenous is not None else 0
        before = blocks.compilations()
        conditions = _step_conditions(self.problem, form, eq)
        loop = blocks.compiled_block(eq, pivots, exogenous, n_trajectory, jit=jit, conditions=conditions)
        if blocks.compilations() == before:
            why += " (from the cache)"
        self._loops[key] = loop
        return loop, why

    def _current(self, loop, block):
        """``(loop, block)``, or the machine-code loop that a background compile has made of ``loop`` since."""
        runs = self._runs.get(id(loop.block), 0)  # the blocks are kept alive by the compiled loop's cache
        self._runs[id(loop.block)] = runs + 1
        machine = compiled_auto.upgraded(loop, start=runs > 0)  # the block's second run starts its compile
        if machine is None:
            return loop, block
        self._replace(loop, machine)
        return machine, "switched to machine code compiled in the background"

    def _replace(self, loop, machine) -> None:
        for key, kept in self._loops.items():
            if kept is loop:
                self._loops[key] = machine
        for key, (problem, setup) in self._setups.items():
            if setup is not None and setup[1] is loop:
                self._setups[key] = (problem, (setup[0], machine, *setup[2:]))

    def refreshed(self, setup):
        """A kept setup with the machine-code loop a background compile has made of its loop since."""
        loop, block = self._current(setup[1], setup[2])
        return (setup[0], loop, block, *setup[3:])

    def compile_if_pays(self, runs: int, steps: int | None = None, beside: bool = False) -> str:
        """``compiled="auto"``: compile the block to machine code now when ``runs`` runs of ``steps`` steps
        (default: those of the prepared problem) would take longer in the virtual machine than the compile
        is predicted to take; the decision, for the provenance ("" where there is nothing to decide).  With
        ``beside``, the compile is only started (in a thread, :func:`~servocon.solvers.compiled_auto.compile_beside`)
        for a job that prepares its runs meanwhile and then waits for it (:meth:`run_many`).

        The hook of every client that runs many maneuvers through one plan (``run_many``, sweeps, searches
        over maneuvers): call it once with the job's size before the runs."""
        setup = self._cached_setup(*self._nominal())
        if self.jit != "auto" or setup is None or setup[1].machine_code or setup[1].pending is None:
            return ""
        form, loop, block, history, times, data, _ = self.refreshed(setup)
        if loop.machine_code:
            return compiled_auto.UPGRADED
        steps = len(times) if steps is None else int(steps)
        probe = times[: blocks.BLOCK]  # one block in the virtual machine: its time per step
        started = time.perf_counter()
        blocks.run_blocks(
            loop,
            history,
            probe,
            self.options.dt,
            data,
            self.problem.trajectory.data(),
            exogenous_function(self.problem),
        )
        per_step = (time.perf_counter() - started) / len(probe)
        predicted = runs * steps * per_step / THREADS
        compile_seconds = len(loop.block.serialize()) * COMPILE_SECONDS_PER_BYTE
        if predicted <= compile_seconds:
            return (
                f"the virtual machine: {runs} runs predicted {predicted:.2g} s there, "
                f"the compile {compile_seconds:.2g} s"
            )
        if beside:
            compiled_auto.compile_beside(loop)
            return f"{compiled_auto.COMPILED_BESIDE} ({predicted:.2g} s against {compile_seconds:.2g} s)"
        self._replace(loop, compiled_auto.compiled_now(loop))
        return f"{compiled_auto.COMPILED_NOW} ({predicted:.2g} s against {compile_seconds:.2g} s)"

    def _nominal(self):
        solved, _ = self._smoothness(self.problem)
        return (solved, None, *self.time_span(solved))

    def _loop_reason(self, loop) -> str:
        """Which loop ran and why, for the provenance."""
        if self.jit is False:
            return "compiled=True: CasADi's virtual machine"
        if not loop.machine_code and not compiler_available():
            warnings.warn(background.NO_COMPILER, ServoconWarning, stacklevel=6)
            return background.NO_COMPILER
        if loop.note:
            return loop.note
        return "compiled='jit': machine code" if self.jit is True else "machine code"

    # -- a run ------------------------------------------------------------------------------------------
    def _setup(self, problem, initial_state, t0, t_end):
        """Everything before the block runs: start, formulation, history, scales and the block."""
        dt, k = self.options.dt, self.order
        steps = int(round((t_end - t0) / dt))
        if abs(t0 + steps * dt - t_end) > 1e-9 * dt or steps < self.depth:
            return None  # t_end off the grid: the Python loop handles the short last step
        init = self.initial_state(problem, t0, initial_state)
        form = self.formulations.for_run(problem, init.q, bind=False)
        check_start(problem, needed_rank(self.analysis, form.name), t0, init.q, form.actuated)
        warn_high_index(problem, form)
        x0 = form.assemble(init.q, init.v, init.u, init.a)
        head_t, head_x = [t0], [x0]
        if initial_state is None and at_rest(problem, t0, self.analysis.index):
            history = np.array([x0] * self.depth)  # at rest before t0: the exact past (see rest_history)
        else:
            # Starting steps as the Python method takes them, until the predictor has its history.
            form = form.bind(problem)
            solver = BDF(form.system, t0, x0, t_end, dt, order=k)  # not at rest: no known past
            for _ in range(self.depth - 1):
                solver.step()
            head_t, head_x = list(solver.times), list(solver.states)
            history = np.array(head_x[::-1][: self.depth])
        start_index = len(head_t)
        times = t0 + dt * np.arange(start_index, steps + 1)
        trajectory = problem.trajectory
        eq, jacobian = self._step_equations(form)
        w1 = exogenous_function(problem)(times[:1])[0]
        alpha0 = float(bdf_coefficients(k)[0])
        J = np.array(jacobian(history[0], alpha0 / dt, w1, problem.parameter_vector))
        scaling = blocks.step_scales(J, history, pivots=False)  # the row order below
        scaled = scaling.rows[:, None] * J * scaling.columns[None, :]
        # The row order is chosen at the model's default parameter values (the run's start and step): a plan
        # run with new parameters then uses the block a fresh problem with those parameters would build, and
        # gives the same numbers (index-3 inputs amplify any other rounding like eps / dt^2, ~1e-10 at 1 ms).
        defaults = np.array([float(v) for v in problem.model.parameters.values()])
        J_defaults = np.array(jacobian(history[0], alpha0 / dt, w1, defaults))
        pivots = blocks.step_scales(J_defaults, history).pivots if np.all(np.isfinite(J_defaults)) else None
        if pivots is None and np.all(np.isfinite(scaled)):  # the run's own, only where the defaults give none
            pivots = blocks.static_pivots(scaled)
        loop, block = self._loop(form, trajectory, eq, pivots, scaled, steps)
        data = np.concatenate([problem.parameter_vector, scaling.rows, scaling.columns])
        return form, loop, block, history, times, data, (head_t, head_x)

    def _cached_setup(self, problem, initial_state, t0, t_end):
        """:meth:`_setup`, kept for the last few data sets started from rest (a warm call repeats nothing)."""
        if initial_state is not None:
            return self._setup(problem, initial_state, t0, t_end)
        key = (id(problem), t0, t_end)
        kept = self._setups.get(key)
        if kept is not None and kept[0] is problem:
            return kept[1]
        setup = self._setup(problem, initial_state, t0, t_end)
        if len(self._setups) >= KEPT_SETUPS:
            self._setups.pop(next(iter(self._setups)))
        self._setups[key] = (problem, setup)  # the problem is kept so that its id is not reused
        return setup

    def _solve(self, problem, initial_state, progress, start, check=False):
        t0, t_end = self.time_span(problem)
        setup = self._cached_setup(problem, initial_state, t0, t_end)
        if setup is None:
            return self.fallback._solve(problem, initial_state, progress, start, check)
        form, loop, block, history, times, data, (head_t, head_x) = setup
        loop, block = self._current(loop, block)
        bar, update = time_bar(progress, t0, t_end)
        loop_start = time.perf_counter()
        try:
            run = blocks.run_blocks(
                loop,
                history,
                times,
                self.options.dt,
                data,
                problem.trajectory.data(),
                exogenous_function(problem),
                None if update is None else (lambda done: update(times[done - 1])),
            )
        finally:
            if bar is not None:
                bar.close()
        self.loop_seconds = time.perf_counter() - loop_start
        if not np.all(run.errors <= blocks.FAILURE_RESIDUAL):
            failed = int(np.argmax(~(run.errors <= blocks.FAILURE_RESIDUAL)))
            result, terms = self.fallback._solve(problem, initial_state, progress, start, check)
            result.provenance["compiled"] = (
                f"a compiled step failed at t = {times[failed]:.6g} s (backward error {run.errors[failed]:.1e}); "
                f"the Python loop re-ran the solve"
            )
            return result, terms
        output = SolverOutput(
            t=np.concatenate([head_t, times]),
            x=np.vstack([np.array(head_x), run.x]),
            stats=SolverStats(
                steps=len(times) + len(head_t) - 1,
                jacobian_evaluations=int(run.jacobians.sum()),
                wall_time=self.loop_seconds,
            ),  # compiled Newton iterations are not counted
            compiled="machine code" if loop.machine_code else "CasADi virtual machine",
            details={"block": block, "loop_reason": self._loop_reason(loop)},
        )
        return finish(self, problem, form, output, start, t0, t_end, check)

    def run_many(self, parameter_sets=None, trajectories=None, summary: bool = True, verify=None) -> list:
        """As :meth:`Plan.run_many`; with summaries and without verification the runs go through the block
        mapped over batches of data sets (:mod:`servocon.routes.many`)."""
        parameter_sets = None if parameter_sets is None else list(parameter_sets)
        trajectories = None if trajectories is None else list(trajectories)
        runs = len(parameter_sets if parameter_sets is not None else trajectories or [])
        # What "auto" chose for this job; the batched route prepares its runs beside the compile, then marches them in
        # its machine code.
        self.last_compile_decision = self.compile_if_pays(runs, beside=summary)
        if not summary:
            return super().run_many(parameter_sets, trajectories, summary, verify)
        return run_many_compiled(self, parameter_sets, trajectories, verify)


def _step_jacobian(template) -> ca.Function:
    """``(x, a0, w, p) -> dF(x, a0 x, w, p)/dx``: the unscaled step Jacobian the scales are taken from."""
    n, n_w = template.n, template.n_exogenous
    x, a0, w = ca.SX.sym("x", n), ca.SX.sym("a0"), ca.SX.sym("w", n_w)
    p = ca.SX.sym("p", template.n_parameters)
    G = template.residual(x, a0 * x, w, p)
    return ca.Function("step_jacobian", [x, a0, w, p], [ca.jacobian(G, x)])


def _step_conditions(problem, form, eq) -> ca.Function | None:
    """``(x, data) -> values`` of the model's validity conditions at a step (for :meth:`CompiledPlan.run_many`,
    which keeps no states), where the formulation carries the accelerations they may depend on."""
    function = compiled_conditions(problem)
    if function is None or not form.carries_accelerations:
        return None
    f, m = form.f, form.m
    x, data = ca.MX.sym("x", eq.n), ca.MX.sym("data", eq.n_data)
    values = function(
        x[:f], x[f : 2 * f], x[2 * f : 2 * f + m], x[2 * f + m : 3 * f + m], data[: eq.n_model_parameters]
    )
    return ca.Function("step_conditions", [x, data], [values])
