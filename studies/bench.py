"""``escortopt bench``: the planner hot path, timed (medians over repeats).

Figures:

* ``dec_cem_step_ms`` -- one Dec-CEM replanning step for 1 PA + 3 escorts, K = 500
  samples, 10 CEM iterations (2 rounds x 5), T = 20, 20 objects, SE reward, on the
  seed-0 environment with the escorts 15 s into a spread-out formation;
* ``dec_cem_step_static_paired`` and ``dec_cem_step_moving`` -- the same step, and the same
  step with moving objects (``objects.motion = 'cv'``, v_obj 1 m/s, the motion-aware belief),
  timed in turn (static, moving, static, ...); the moving row's ratio is the median of the
  per-pair ratios, with their quartiles;
* ``step_icem``, ``step_mppi``, ``step_predictive_sampling`` -- the same team step with
  each sampler on every robot at its configured budget, with its ratio to the step;
* ``dec_cem_step_k200`` -- the same step at Dec-CEM's default K = 200, and
  ``step_fast_team`` with the samplers study's fast team (``FAST_CELLS[0]``: MPPI, 200
  samples, 1 iteration, 1 round) and its ratio to that (printed with a ``k``);
  ``step_fast_team_detection`` the same fast team with the detection-aware prediction
  (the search study's fast-team cells), ``dec_cem_step_k200_detection`` Dec-CEM at K = 200
  with it, ``step_lean_team_detection`` the search study's lean team (Dec-CEM at 0.4 of
  its samples) and ``step_lean_escorts_detection`` its lean escorts (the PA at K = 200,
  the escorts at 40 samples) with it, each with its ratio to the same K = 200 SE step;
* ``dec_cem_step_bicycle`` -- the same step with a bicycle PA (``[robots.pa] model =
  "bicycle"``), and ``dec_cem_step_casadi_pa`` with the PA given only as a CasADi step
  function (``examples/custom_robot.py``, rolled out over the samples' vector lanes); each
  with its ratio to the unicycle step of the same run; ``casadi_rollout_lanes``,
  ``_exact`` and ``_vm``: that robot's rollout (500 x 20 steps) over the lanes, through
  CasADi's mapped graph compiled, and in CasADi's virtual machine, timed in turn, the
  last two with their per-pair ratio to the first (printed with an ``l``);
* ``pa_reward_throughput`` -- PA-reward throughput, K = 1000, T = 20, 20 objects, in million
  avoid terms (K x T x N) per second, rollout included;
* ``ipopt_pa_warm`` -- one warm IPOPT re-solve of the PA's problem (T = 20, N = 20), and
  ``ipopt_pa_warm_options`` the same with IPOPT's warm-start options (``solvers.ipopt.warm_start``);
* ``ilqr_pa_warm`` -- the iLQR PA re-solve (``escortopt.solvers.ilqr``) from the same shifted plan,
  timed interleaved with IPOPT's re-solve with its warm-start options (one iLQR, one IPOPT,
  ...): the median and quartiles of the per-pair ratio iLQR / IPOPT (printed with an
  ``i``), and the reward each reaches with its regret (the better of the two minus it);
* ``ipopt_joint_warm`` (``_options``) -- the same for the centralised problem of the PA and
  the 3 escorts of the step's setting (:class:`escortopt.solvers.CentralisedIpopt`);
* ``worker_peak_mb`` -- peak resident memory of a fresh process that runs one default
  SE episode the way a sweep worker does.

The first two are also run on the plain numpy reference backend in the same run, and the
ratio is printed.  Every ratio to a step (the detection-aware, moving, sampler, fast-team,
bicycle and CasADi-robot rows) comes from pairs timed in turn with that step (step, row,
step, row, ...): the median of the per-pair ratios and their quartiles (rows timed one
after another drift apart on a shared machine, a pair does not).
``--markdown FILE`` writes the tables as the README shows them;
``--breakdown`` adds where the step's time goes (a timer around each hot-path entry point),
for the step and for the detection-aware step.
``--scaling`` adds a table of the step time against the number of objects (map scaled to
keep the density), escorts, horizon and samples.  ``--drawing`` adds ``draw_episode_2000``:
``escortopt run``'s figure of the default episode on a 1,000 m map with 2,000 objects, in
seconds, with its ratio to that episode's planning time (printed with a ``p``; the target
is at most 2x); it plans one such episode (100 steps), so it is not in the default run.

Run it on an otherwise idle machine; it uses one core.
"""

from __future__ import annotations

import json
import platform
import statistics
import time
from dataclasses import replace
from typing import Any

import numpy as np

from escortopt import Config, PlanningContext, Team, environment
from escortopt.params import Planner, Robot, Solvers
from escortopt.robots import robot_model
from escortopt.sensor import measure
from escortopt.solvers.cem_settings import Cem


def _timed(fn, repeats: int, warmup: int = 2) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def scaled(cfg: Config, n_objects: int) -> Config:
    """``cfg`` with ``n_objects`` objects; more than 20 come on a map scaled to keep the
    paper's object density (2,000 objects: a 1,000 m map), the object region, start
    height and goal scaled with it."""
    scale = max(1.0, (n_objects / 20) ** 0.5)
    sc = cfg.scenario
    return cfg.replace(scenario=replace(sc, n_objects=n_objects, map_size=sc.map_size * scale,
                                        object_region=(sc.object_region[0] * scale, sc.object_region[1] * scale),
                                        start=(sc.start[0], sc.start[1] * scale),
                                        goal=(sc.goal[0] * scale, sc.goal[1] * scale)))


def bench_context(escorts: int = 3, samples: int = 500, horizon: int = 20, n_objects: int = 20,
                  method: str = "se", pa: Robot | None = None, seed: int = 0) -> PlanningContext:
    """A mid-episode planning problem: PA 10 m along, escorts fanned out ahead of it.
    More than 20 objects come on a map scaled to keep the paper's object density, with
    the robots at the same place relative to the object region; ``seed``: the environment's
    (the bench's figures are on seed 0)."""
    cfg = Config(method=method, escorts=escorts, seed=seed,
                 planner=Planner(rounds=2, horizon=horizon),
                 solvers=Solvers(cem=Cem(samples=samples, elites=max(2, samples // 10), iterations=5)))
    if pa is not None:
        cfg = cfg.replace(robots=replace(cfg.robots, pa=pa))
    cfg = scaled(cfg, n_objects)
    team = Team.from_config(cfg)
    objects, belief = environment(cfg)
    # the robots sit where they do on the paper's map relative to the objects (the PA at
    # the left edge of the object region, mid-height): the same neighbourhood at any scale
    states = [x.copy() for x in team.starts]
    x, y = cfg.scenario.object_region[0], cfg.scenario.start[1]
    states[0][:3] = (x, y, 0.0)
    for j, r in enumerate(team.escorts):
        states[r][:3] = (x + 20.0, y + 15.0 * (j - (escorts - 1) / 2), 0.0)
    meas = measure(np.array([states[r][:2] for r in team.escorts]), objects, cfg.sensor.range, cfg.sensor.noise_std,
                   np.random.default_rng(1))
    belief = belief.update(meas, cfg.sensor.noise_std)
    return PlanningContext(cfg, team, tuple(states), belief, (True,) * len(team))


def moving_context(ctx: PlanningContext, v_obj: float = 1.0) -> PlanningContext:
    """The same problem in a moving world: 'cv' objects at up to ``v_obj`` m/s and
    the motion-aware belief of the same prior, updated with the same measurements."""
    from escortopt.belief import Belief
    from escortopt.motion import velocity_prior_variance

    cfg = ctx.config
    cfg = cfg.replace(objects=replace(cfg.objects, motion="cv", v_obj=v_obj))
    objects, prior = environment(cfg)
    meas = measure(np.array([ctx.states[r][:2] for r in ctx.team.escorts]), objects, cfg.sensor.range,
                   cfg.sensor.noise_std, np.random.default_rng(1))
    belief = Belief.moving_prior(prior, velocity_prior_variance(v_obj)).update(meas, cfg.sensor.noise_std)
    return replace(ctx, config=cfg, belief=belief)


def interleaved(fns, repeats: int, warmup: int = 2) -> list[list[float]]:
    """Wall times of each function, timed in turn (A, B, A, B, ...) so that the machine's
    drift falls on every row alike."""
    for _ in range(warmup):
        for fn in fns:
            fn()
    out: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for j, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            out[j].append(time.perf_counter() - t0)
    return out


def ratio_spread(a: list[float], b: list[float]) -> tuple[float, float, float]:
    """The median and quartiles (:func:`quartiles`) of the per-pair ratios a_i / b_i."""
    r = [x / y for x, y in zip(a, b, strict=True)]
    return (statistics.median(r), *quartiles(r))


def moving_step_rows(ctx: PlanningContext, repeats: int) -> list[dict]:
    """The Dec-CEM step with moving objects (cv, v_obj 1, the motion-aware belief) beside
    the static step, interleaved; the ratio per pair with its spread."""
    mov = moving_context(ctx)
    planners = [step_planner(c) for c in (ctx, mov, with_settings(mov, COUNTING))]
    static, moving, counting = interleaved(planners, repeats)
    med, lo, hi = ratio_spread(moving, static)
    rows = [_row("dec_cem_step_static_paired", "ms", "the Dec-CEM step, timed in turn with the next rows",
                 [1e3 * v for v in static]),
            _row("dec_cem_step_moving", "ms", "the same step with moving objects (objects.motion = 'cv', v_obj = 1 "
                 "m/s, the motion-aware belief)", [1e3 * v for v in moving]),
            _row("dec_cem_step_moving_counting", "ms", "the moving step with causal credit (lead 2) and the PA "
                 "counting on its escorts (hedge 0.9)", [1e3 * v for v in counting])]
    rows[1].update(ratio_vs_step=med, ratio_q1=lo, ratio_q3=hi, ratio_of="dec_cem_step_static_paired (per pair)")
    med, lo, hi = ratio_spread(counting, moving)
    rows[2].update(ratio_vs_step=med, ratio_q1=lo, ratio_q3=hi, ratio_of="dec_cem_step_moving (per pair)")
    return rows


COUNTING = {"planner.look_credit": "causal", "planner.look_lead": 2, "planner.pa_counts_on_escorts": True,
            "planner.look_hedge": 0.9}
"""The moving counting row's settings (docs/model.md, When information arrives)."""


def _summary(name: str, seconds: list[float], unit_scale: float, unit: str) -> dict:
    vals = [s * unit_scale for s in seconds]
    return {"figure": name, "unit": unit, "median": statistics.median(vals), "min": min(vals),
            "max": max(vals), "repeats": len(vals)}


def with_backend(ctx: PlanningContext, backend: str) -> PlanningContext:
    return replace(ctx, config=ctx.config.replace(planner=replace(ctx.config.planner, backend=backend)))


def with_prediction(ctx: PlanningContext, prediction: str) -> PlanningContext:
    return replace(ctx, config=ctx.config.replace(planner=replace(ctx.config.planner, prediction=prediction)))


def step_planner(ctx: PlanningContext, solver: str = "cem"):
    """A callable that runs one team replanning step on ``ctx`` with ``solver`` on every robot."""
    from escortopt.solvers import DecentralisedTeam

    planner = DecentralisedTeam(solver)
    planner.reset(ctx.team, ctx.config, np.random.SeedSequence(0))

    def step():
        plan = planner.plan(ctx)
        # the team survives a robot's failing solver (its previous plan shifted): a bench that
        # timed that would time the failure handling, so a failed plan stops it
        failed = [f"robot {r}: {st.get('status')}" for r, st in enumerate(plan.stats) if "fallback" in st]
        if failed:
            raise RuntimeError(f"a timed step's plan failed ({'; '.join(failed)}), so its time would not be the "
                               f"planner's")
        return plan
    return step


def paired_ratio(row: dict, ref, fn, repeats: int, ratio_of: str = "dec_cem_step") -> dict:
    """Time ``fn`` in turn with the reference ``ref`` (ref, fn, ref, fn, ...: absolute
    times on a shared machine drift between rows timed one after another, a ratio within a
    pair does not) and add to ``row`` the median of the per-pair ratios fn / ref and their
    quartiles, with the reference's median in those pairs."""
    ref_s, own = interleaved([ref, fn], repeats)
    med, q1, q3 = ratio_spread(own, ref_s)
    row.update(ratio_vs_step=med, ratio_q1=q1, ratio_q3=q3, ratio_of=f"{ratio_of} (per pair)",
               pair_reference_median=1e3 * statistics.median(ref_s))
    return row


def step_seconds(ctx: PlanningContext, repeats: int, solver: str = "cem") -> list[float]:
    """Wall times of repeated team replanning steps on one problem, every robot planning
    with ``solver`` (Dec-CEM by default)."""
    from escortopt.solvers import DecentralisedTeam

    planner = DecentralisedTeam(solver)
    planner.reset(ctx.team, ctx.config, np.random.SeedSequence(0))
    return _timed(lambda: planner.plan(ctx), repeats)


SAMPLERS = ("icem", "mppi", "predictive-sampling")
"""The sampling planners timed beside Dec-CEM, each at its configured budget."""


def fast_team(ctx: PlanningContext) -> tuple[str, str, PlanningContext]:
    """The samplers study's first fast cell on ``ctx``: its name, its solver and the
    context with its settings."""
    from .samplers import CELLS, FAST_CELLS

    cell = FAST_CELLS[0]
    return cell, CELLS[cell][0], with_settings(ctx, CELLS[cell][1])


def search_team(ctx: PlanningContext, team: str) -> tuple[str, PlanningContext]:
    """The search study's team ``team`` (a key of :data:`escortopt.studies.search.TEAMS`) on ``ctx``:
    its solver and the context with its settings."""
    from .search import TEAMS

    solver, fields = TEAMS[team]
    return solver, with_settings(ctx, fields)


def cem_budget(ctx: PlanningContext) -> str:
    """Dec-CEM's budget on ``ctx`` in words (a bench row's description, read from its config)."""
    cem, rounds = ctx.config.solvers.cem, ctx.config.planner.rounds
    (pa, pa_elites), (ea, ea_elites) = cem.budget(False), cem.budget(True)
    robots = (f"{pa} samples, {pa_elites} elites" if (pa, pa_elites) == (ea, ea_elites)
              else f"the PA at {pa} samples, {pa_elites} elites, the escorts at {ea} samples, {ea_elites} elites")
    return f"Dec-CEM, {robots}, {cem.iterations} iterations a round, {rounds} rounds"


def with_settings(ctx: PlanningContext, fields: dict[str, Any]) -> PlanningContext:
    """``ctx`` with its config's dotted fields set (a study cell's settings)."""
    from .sweep import set_field

    cfg = ctx.config
    for name, value in fields.items():
        cfg = set_field(cfg, name, value)
    return replace(ctx, config=cfg)


def custom_robot() -> Robot | None:
    """The config of the example's robot given only symbolically (a unicycle with a speed
    control, ``examples/custom_robot.py``), saved to a temporary file; None if the example
    is not there (an installed package without the repository)."""
    import importlib.util
    import tempfile
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "custom_robot.py"
    if not path.is_file():
        return None
    spec = importlib.util.spec_from_file_location("custom_robot", path)
    if spec is None or spec.loader is None:
        return None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.robot_config(Path(tempfile.mkdtemp(prefix="escortopt-bench-")) / "speed_unicycle.casadi")


def casadi_rollout_rows(robot, repeats: int, samples: int = 500, horizon: int = 20) -> list[dict]:
    """The CasADi robot's batched rollout (``samples`` x ``horizon`` steps, the samplers'
    call) three ways, timed in turn: over the samples' vector lanes
    (:func:`escortopt.codegen.lanes`, the samplers' path), CasADi's mapped graph compiled
    (:func:`escortopt.codegen.compiled`, bit for bit the virtual machine) and CasADi's
    virtual machine; the last two with their per-pair ratio to the first.  Only the rows
    whose path this machine can build."""
    from escortopt import codegen

    U = robot.clip(np.random.default_rng(0).uniform(-1, 1, (samples, horizon, robot.nu)))
    x0, dt = robot.start(0.0, 0.0, 0.3), 0.5
    cols = U.transpose(2, 0, 1).reshape(robot.nu, samples * horizon)
    vm = robot.horizon_graph(horizon, samples)
    exact = codegen.compiled(vm)
    lanes = robot.lanes()
    fns, names = [], []
    if lanes is not None:
        S0, UL = np.repeat(x0[:, None], samples, 1), np.ascontiguousarray(U.transpose(1, 2, 0))
        fns.append(lambda: lanes(S0, UL, dt, robot.params))
        names.append(("casadi_rollout_lanes", "over the samples' vector lanes (escortopt.codegen.lanes)"))
    if exact is not None:
        fns.append(lambda: exact(x0, cols, dt, robot.params))
        names.append(("casadi_rollout_exact", "CasADi's mapped graph compiled (codegen.compiled, bit for bit)"))
    fns.append(lambda: vm(x0, cols, dt, robot.params))
    names.append(("casadi_rollout_vm", "CasADi's virtual machine (Function.map)"))
    times = interleaved(fns, repeats)
    rows: list[dict] = []
    for (name, how), ts in zip(names, times, strict=True):
        row = _row(name, "ms", f"the CasADi robot's rollout, {samples} x {horizon} steps: {how}",
                   [1e3 * v for v in ts])
        if lanes is not None and rows:
            med, q1, q3 = ratio_spread(ts, times[0])
            row.update(ratio_vs_step=med, ratio_q1=q1, ratio_q3=q3, ratio_of="casadi_rollout_lanes (per pair)")
        rows.append(row)
    return rows


def pa_reward_seconds(ctx: PlanningContext, repeats: int) -> list[float]:
    score = ctx.objective(0).condition({})
    U = np.random.default_rng(0).normal(0, 0.3, (ctx.config.solvers.cem.samples, ctx.config.planner.horizon, 1))
    return _timed(lambda: score(U), repeats)


def with_warm_ipopt(ctx: PlanningContext) -> PlanningContext:
    """The context with ``solvers.ipopt.warm_start`` on (IPOPT's own warm start)."""
    sol = ctx.config.solvers
    return replace(ctx, config=ctx.config.replace(solvers=sol.replace(ipopt=replace(sol.ipopt, warm_start=True))))


def _as_shifted(U: np.ndarray) -> np.ndarray:
    """A solution (T, nu) with its last control reset to zero, as a plan shifted by one step
    ends: the start a receding-horizon re-solve has when nothing else has changed."""
    return np.concatenate([np.asarray(U, float)[:-1], np.zeros((1, *np.shape(U)[1:]))])


def _ipopt_shifted(ctx: PlanningContext):
    """An IPOPT solver of the PA's problem after one solve, and the start of a warm re-solve:
    its solution and bound multipliers with the last control reset, as a shifted plan's is."""
    from escortopt.solvers.ipopt_mpc import IpoptSolver

    solver = IpoptSolver(ctx.config, np.random.default_rng(0))
    solver.start(ctx, 0, None)
    solver.improve({})
    plan = _as_shifted(solver.finish().controls)
    nu = plan.shape[1]
    assert solver.multipliers is not None, "a solve leaves its multipliers"
    multipliers = _as_shifted(solver.multipliers.reshape((-1, nu), order="F")).ravel(order="F")
    return solver, plan, multipliers


def ipopt_warm_seconds(ctx: PlanningContext, repeats: int) -> list[float]:
    """One IPOPT re-solve of the PA's problem from its own last solution, its last control
    reset as a shifted plan's is (given as the initial guess, with the bound multipliers
    likewise)."""
    solver, plan, multipliers = _ipopt_shifted(ctx)

    def resolve():
        solver.start(ctx, 0, None)
        solver.set_initial_guess(plan, multipliers)
        solver.improve({})
    return _timed(resolve, repeats)


def ilqr_vs_ipopt_warm(ctx: PlanningContext, repeats: int) -> dict[str, Any]:
    """The iLQR PA warm re-solve timed interleaved with IPOPT's warm re-solve with its
    warm-start options (``solvers.ipopt.warm_start``), on the same problem from the same start.

    IPOPT solves the PA's problem once; its solution with the last control reset (as a
    shifted plan ends, :func:`_as_shifted`) is the start of both re-solves (IPOPT gets its
    multipliers shifted likewise, as in :func:`ipopt_warm_seconds`; iLQR's box-QP warm start
    is reset, as after ``set_initial_guess``).  After 2 warm-up pairs, ``repeats`` pairs are
    timed A, B, A, B, ... in this process, so both see the same load; each pair gives a ratio
    iLQR / IPOPT.  Returns the times (s, per solver), the per-pair ratios, the reward each
    re-solve reaches (both on IPOPT's evaluation of the PA's reward) and their iterations."""
    from escortopt.solvers.ilqr import IlqrSolver
    from escortopt.solvers.symbolic_reward import vec

    warm = with_warm_ipopt(ctx)
    ipopt, plan, multipliers = _ipopt_shifted(warm)
    ilqr = IlqrSolver(ctx.config, np.random.default_rng(0))

    def resolve_ipopt():
        ipopt.start(warm, 0, None)
        ipopt.set_initial_guess(plan, multipliers)
        ipopt.improve({})

    def resolve_ilqr():
        ilqr.start(ctx, 0, None)
        ilqr.set_initial_guess(plan)
        ilqr.improve({})

    ilqr_s, ipopt_s = interleaved([resolve_ilqr, resolve_ipopt], repeats)
    times = {"ilqr": ilqr_s, "ipopt": ipopt_s}
    plans = {"ilqr": ilqr.finish(), "ipopt": ipopt.finish()}
    assert ipopt.p is not None
    rewards = {name: ipopt.problem.value(vec(plan.controls), ipopt.p) for name, plan in plans.items()}
    ratios = [a / b for a, b in zip(times["ilqr"], times["ipopt"], strict=True)]
    return {"seconds": times, "ratios": ratios, "rewards": rewards,
            "iterations": {name: plan.stats.iterations for name, plan in plans.items()},
            "converged": {name: bool(plan.stats.success) for name, plan in plans.items()}}


def ilqr_row(ctx: PlanningContext, repeats: int) -> dict:
    """The ``ilqr_pa_warm`` figure from :func:`ilqr_vs_ipopt_warm`: iLQR's times, and the
    median and quartiles of the per-pair ratio iLQR / IPOPT, IPOPT's median in the same
    pairs, the rewards both reach and their regret (the better reward minus each)."""
    pair = ilqr_vs_ipopt_warm(ctx, repeats)
    row = _row("ilqr_pa_warm", "ms", "iLQR PA warm re-solve from the shifted plan, interleaved with the "
               "ipopt_pa_warm_options re-solve", [1e3 * v for v in pair["seconds"]["ilqr"]])
    q1, q3 = quartiles(pair["ratios"])
    best = max(pair["rewards"].values())
    row.update(ratio_vs_ipopt=statistics.median(pair["ratios"]), ratio_q1=q1, ratio_q3=q3,
               ipopt_median=1e3 * statistics.median(pair["seconds"]["ipopt"]),
               reward=pair["rewards"]["ilqr"], ipopt_reward=pair["rewards"]["ipopt"],
               regret=best - pair["rewards"]["ilqr"], ipopt_regret=best - pair["rewards"]["ipopt"],
               iterations=pair["iterations"]["ilqr"], ipopt_iterations=pair["iterations"]["ipopt"],
               converged=pair["converged"]["ilqr"], ipopt_converged=pair["converged"]["ipopt"])
    return row


def quartiles(values: list[float]) -> tuple[float, float]:
    """The first and third quartiles (the median itself when there is one value)."""
    if len(values) < 2:
        return values[0], values[0]
    q = statistics.quantiles(values, n=4, method="inclusive")
    return q[0], q[2]


def joint_warm_seconds(ctx: PlanningContext, repeats: int) -> list[float]:
    """One re-solve of the centralised IPOPT problem (every robot's controls at once)
    from its own last solution, each robot's last control reset as in
    :func:`ipopt_warm_seconds` (given as the initial guess, with its multipliers)."""
    from escortopt.solvers import CentralisedIpopt

    planner = CentralisedIpopt()
    planner.reset(ctx.team, ctx.config, np.random.SeedSequence(0))
    solution = [_as_shifted(c) for c in planner.plan(ctx).controls]
    multipliers = [_as_shifted(m.reshape((-1, c.shape[1]), order="F")).ravel(order="F")
                   for m, c in zip(planner.multipliers, solution, strict=True)]

    def resolve():
        planner.set_initial_guess(solution, multipliers)
        planner.plan(ctx)
    return _timed(resolve, repeats)


def peak_rss_mb() -> float:
    """This process's peak resident memory.  On Linux, VmHWM of /proc/self/status: the
    peak of this address space only (``ru_maxrss`` survives ``exec``, so a spawned
    worker would report its parent's size at the fork if that was larger)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _episode_peak_mb() -> float:
    from escortopt import run_episode
    from escortopt.solvers import DecCEM

    run_episode(Config(), DecCEM())
    return peak_rss_mb()


def worker_peak_mb() -> float:
    """Peak resident memory of a fresh spawned process running one default episode."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
        return pool.submit(_episode_peak_mb).result()


def _row(name, unit, setting, values, baseline=None, higher_is_better=False) -> dict:
    row = {"figure": name, "unit": unit, "setting": setting, "median": statistics.median(values),
           "min": min(values), "max": max(values), "repeats": len(values)}
    if baseline is not None:
        row["numpy_median"] = statistics.median(baseline)
        row["ratio_vs_numpy"] = (row["median"] / row["numpy_median"] if higher_is_better
                                 else row["numpy_median"] / row["median"])
    return row


BREAKDOWN = (("escortopt.kernels", "EscortKernel.__call__", "escort reward, per CEM iteration"),
             ("escortopt.kernels", "EscortKernel.__init__", "escort reward, per round (PA samples' terms)"),
             ("escortopt.kernels", "pa_reward", "PA reward"),
             ("escortopt.solvers.cem", "clipped_gaussian", "sampling (ziggurat)"),
             ("escortopt.kernels", "rollout_positions", "rollouts"),
             ("escortopt.kernels", "visit_counts", "teammates' visit counts, per round"))
"""The hot-path entry points timed by :func:`step_breakdown`: (module, attribute, label)."""
DETECTION_BREAKDOWN = (
    ("escortopt.kernels", "DetectionKernel.__call__", "detection-aware escort reward, per CEM iteration"),
    ("escortopt.kernels.looks", "_escort_looks_k", "of which: the own plan's corridor terms", True),
    ("escortopt.kernels.looks", "_pairs_info", "of which: the information of the pairs seen", True),
    ("escortopt.kernels.avoid", "_pairs_delta", "of which: the PA samples' terms of the pairs seen", True),
    ("escortopt.kernels", "DetectionKernel.__init__", "detection-aware escort reward, per round (PA samples' terms)"),
    ("escortopt.kernels", "looks_kernel", "teammates' corridor terms, per round"),
    ("escortopt.kernels", "pa_reward", "PA reward"),
    ("escortopt.solvers.cem", "clipped_gaussian", "sampling (ziggurat)"),
    ("escortopt.kernels", "rollout_positions", "rollouts"))
"""The same for the detection-aware step (planner.prediction = 'detection'); a fourth
field True marks a part of the entry point above it (timed only while that one runs, and
not added to the rest).  The teammates' corridor terms call the corridor kernel too,
through ``looks_kernel``, which is how the own plan's are told apart: only the calls from
``DetectionKernel.__call__`` are counted in its row."""


def step_breakdown(ctx: PlanningContext, repeats: int, parts=BREAKDOWN) -> list[dict]:
    """Where a Dec-CEM step's time goes: the time per step spent in each entry point of
    ``parts`` (wrapped with a timer for the measurement, then restored), and the rest."""
    import importlib

    from escortopt.solvers import DecCEM

    labels = [part[2] for part in parts]
    nested = {part[2] for part in parts if len(part) > 3 and part[3]}
    parent: dict[str, str] = {}  # a nested part's entry point: the last one above it not nested
    for label in labels:
        if label not in nested:
            top = label
        parent[label] = top
    spent: dict[str, float] = {label: 0.0 for label in labels}
    calls: dict[str, int] = {label: 0 for label in labels}
    running: dict[str, int] = {label: 0 for label in labels}  # calls of each entry point under way
    restore = []
    for module, attr, label, *_ in parts:
        owner = importlib.import_module(module)
        name = attr
        if "." in attr:
            cls, name = attr.split(".")
            owner = getattr(owner, cls)
        original = getattr(owner, name)

        def timed(*args, _f=original, _label=label, _parent=parent[label], **kwargs):
            if _parent != _label and not running[_parent]:
                return _f(*args, **kwargs)  # a nested part called from elsewhere
            running[_label] += 1
            t0 = time.perf_counter()
            try:
                return _f(*args, **kwargs)
            finally:
                spent[_label] += time.perf_counter() - t0
                calls[_label] += 1
                running[_label] -= 1
        restore.append((owner, name, original))
        setattr(owner, name, timed)
    try:
        planner = DecCEM()
        planner.reset(ctx.team, ctx.config, np.random.SeedSequence(0))
        for _ in range(2):
            planner.plan(ctx)
        for label in spent:
            spent[label], calls[label] = 0.0, 0
        t0 = time.perf_counter()
        for _ in range(repeats):
            planner.plan(ctx)
        total = (time.perf_counter() - t0) / repeats
    finally:
        for owner, name, original in reversed(restore):
            setattr(owner, name, original)
    rows: list[dict[str, Any]] = [{"part": label, "ms_per_step": 1e3 * spent[label] / repeats,
                                   "calls_per_step": calls[label] / repeats, "nested": label in nested}
                                  for label in labels]
    rows.append({"part": "everything else (Python: CEM loop, team, channel)",
                 "ms_per_step": 1e3 * total - sum(r["ms_per_step"] for r in rows if not r["nested"]),
                 "calls_per_step": None, "nested": False})
    rows.append({"part": "whole step", "ms_per_step": 1e3 * total, "calls_per_step": None, "nested": False})
    return rows


def scaling_table(repeats: int = 5, objects=(20, 200, 2000), escorts=(1, 2, 3), horizons=(10, 20, 40),
                  samples=(100, 500, 1000)) -> list[dict]:
    """Median step time as one size grows from the bench setting (N=20, 3 escorts, T=20,
    K=500); more objects come with a map scaled to keep the object density."""
    rows = []
    base: dict[str, Any] = dict(escorts=3, samples=500, horizon=20, n_objects=20)
    grid = ([("objects", n, dict(base, n_objects=n)) for n in objects]
            + [("escorts", e, dict(base, escorts=e)) for e in escorts]
            + [("horizon", t, dict(base, horizon=t)) for t in horizons]
            + [("samples", k, dict(base, samples=k)) for k in samples])
    ref = None
    for axis, value, kw in grid:
        ctx = bench_context(**kw)
        med = statistics.median(step_seconds(ctx, repeats)) * 1e3
        if axis == "objects" and value == 20:
            ref = med
        rows.append({"axis": axis, "value": value, "step_ms": med,
                     "vs_bench_setting": med / ref if ref else None})
    return rows


def drawing_row(n_objects: int = 2000, repeats: int = 3, base: Config | None = None) -> dict:
    """``escortopt run``'s figure at scale, against the episode's planning time.

    The default episode (SE, 2 escorts, 100 s time limit) on the map of :func:`scaled`
    with ``n_objects`` objects (2,000: a 1,000 m map), planned in this process as
    ``escortopt run`` plans it (after a one-step episode of the same setting as a
    warm-up), then :func:`escortopt.studies.plots.draw_episode` of its record, ``repeats`` times
    (the first, cold one included).  The planning time is the recorded time of every
    plan, summed over steps and robots (they plan one after another in one process);
    the target is drawing <= 2x planning.  ``base`` replaces the default config (the
    tests' small planner).
    """
    import tempfile
    from pathlib import Path

    from escortopt import run_episode
    from escortopt.solvers import DecentralisedTeam

    from .plots import draw_episode

    cfg = scaled(base if base is not None else Config(), n_objects)
    run_episode(cfg.replace(task=replace(cfg.task, time_limit=cfg.dynamics.dt)), DecentralisedTeam("cem"))
    data = run_episode(cfg, DecentralisedTeam("cem")).to_dict()
    planning = float(np.sum(data["planning_time_s"]["per_step_per_robot"]))
    with tempfile.TemporaryDirectory(prefix="escortopt-bench-") as tmp:
        seconds = _timed(lambda: draw_episode(data, Path(tmp) / "episode.png"), repeats, warmup=0)
    size = data["parameters"]["scenario"]["map_size"]
    row = _row(f"draw_episode_{n_objects}", "s", f"escortopt run's figure of the default episode on a {size:g} m "
               f"map with {n_objects} objects ({data['steps']} steps, planned in {planning:.1f} s)", seconds)
    row.update(planning_s=planning, episode_wall_s=float(data["wall_time_s"]), steps=int(data["steps"]),
               ratio_vs_planning=row["median"] / planning)
    return row


def run_bench(repeats: int = 15, json_path: str | None = None, scaling: bool = False,
              markdown_path: str | None = None, breakdown: bool = False, drawing: bool = False) -> dict:
    results: dict[str, Any] = {"machine": {"python": platform.python_version(), "numpy": np.__version__,
                           "processor": platform.processor() or platform.machine()}, "figures": []}
    ctx = bench_context()
    fast, slow = step_seconds(ctx, repeats), step_seconds(with_backend(ctx, "numpy"), max(3, repeats // 3))
    results["figures"].append(_row("dec_cem_step", "ms", "1 PA + 3 EAs, K=500, 10 iterations (2 rounds x 5), "
                                   "T=20, N=20, SE", [1e3 * v for v in fast], [1e3 * v for v in slow]))
    # every ratio to a step comes from pairs timed in turn with it
    step = step_planner(ctx)
    pairs = max(3, repeats // 3)
    # the detection-aware SE step (planner.prediction = 'detection') beside it
    detect_fn = step_planner(with_prediction(ctx, "detection"))
    detect = _timed(detect_fn, pairs)
    results["figures"].append(paired_ratio(_row("dec_cem_step_detection", "ms", "the same step with the "
                                                "detection-aware prediction (planner.prediction = 'detection')",
                                                [1e3 * v for v in detect]), step, detect_fn, pairs))
    results["figures"] += moving_step_rows(ctx, repeats)
    for name in SAMPLERS:
        fn = step_planner(ctx, name)
        budget = getattr(ctx.config.solvers, name.replace("-", "_"))
        results["figures"].append(paired_ratio(_row(
            f"step_{name.replace('-', '_')}", "ms", f"the same team step with {name} on every robot "
            f"({budget.samples} samples x {budget.iterations} iterations a round)",
            [1e3 * v for v in _timed(fn, repeats)]), step, fn, repeats))
    # the target of a team at a third of Dec-CEM's time: Dec-CEM at its default K = 200
    # against the fast team of the samplers study, on the same problem
    ctx200 = bench_context(samples=Cem().samples)
    default = step_planner(ctx200)
    results["figures"].append(_row("dec_cem_step_k200", "ms", "the same step at Dec-CEM's default K=200",
                                   [1e3 * v for v in _timed(default, repeats)]))
    cell, solver, quick = fast_team(ctx200)
    fn = step_planner(quick, solver)
    results["figures"].append(paired_ratio(_row("step_fast_team", "ms", f"the samplers study's {cell} on every "
                                                "robot", [1e3 * v for v in _timed(fn, repeats)]),
                                           default, fn, repeats, "dec_cem_step_k200"))
    # the safer planner at the paper's price -- the fast team with the detection-aware
    # prediction (the search study's fast-team cells), against Dec-CEM's SE step at its default K
    fn = step_planner(with_prediction(quick, "detection"), solver)
    results["figures"].append(paired_ratio(_row("step_fast_team_detection", "ms", f"the same {cell} team with the "
                                                "detection-aware prediction", [1e3 * v for v in _timed(fn, repeats)]),
                                           default, fn, repeats, "dec_cem_step_k200"))
    # ... Dec-CEM itself at that K with the prediction, and the search study's lean team (Dec-CEM
    # at 0.4 of its samples) with it
    fn = step_planner(with_prediction(ctx200, "detection"))
    results["figures"].append(paired_ratio(_row("dec_cem_step_k200_detection", "ms", "Dec-CEM at K=200 with the "
                                                "detection-aware prediction", [1e3 * v for v in _timed(fn, pairs)]),
                                           default, fn, pairs, "dec_cem_step_k200"))
    from .search import LEAN_ESCORTS, LEAN_TEAM

    for row, team in (("step_lean_team_detection", LEAN_TEAM), ("step_lean_escorts_detection", LEAN_ESCORTS)):
        solver, lean = search_team(ctx200, team)
        fn = step_planner(with_prediction(lean, "detection"), solver)
        results["figures"].append(paired_ratio(_row(row, "ms", f"the search study's {team} team ({cem_budget(lean)}) "
                                                    "with the detection-aware prediction",
                                                    [1e3 * v for v in _timed(fn, repeats)]),
                                               default, fn, repeats, "dec_cem_step_k200"))
    fn = step_planner(bench_context(pa=Robot(model="bicycle")))
    results["figures"].append(paired_ratio(_row("dec_cem_step_bicycle", "ms", "the same with a bicycle PA",
                                                [1e3 * v for v in _timed(fn, repeats)]), step, fn, repeats))
    custom = custom_robot()
    if custom is not None:
        fn = step_planner(bench_context(pa=custom))
        results["figures"].append(paired_ratio(_row("dec_cem_step_casadi_pa", "ms", "the same with the PA given "
                                                    "only as a CasADi step (examples/custom_robot.py)",
                                                    [1e3 * v for v in _timed(fn, pairs)]), step, fn, pairs))
        results["figures"] += casadi_rollout_rows(robot_model(custom), repeats)  # its rollout three ways
    ctx_pa = bench_context(escorts=1, samples=1000)
    terms = 1000 * 20 * len(ctx_pa.belief.info) / 1e6
    fast = pa_reward_seconds(ctx_pa, repeats * 4)
    slow = pa_reward_seconds(with_backend(ctx_pa, "numpy"), repeats)
    results["figures"].append(_row("pa_reward_throughput", "Mterm/s", "K=1000, T=20, N=20 (rollout included)",
                                   [terms / v for v in fast], [terms / v for v in slow], higher_is_better=True))
    results["figures"].append(_row("ipopt_pa_warm", "ms", "PA alone, T=20, N=20, warm re-solve",
                                   [1e3 * v for v in ipopt_warm_seconds(ctx_pa, repeats * 2)]))
    results["figures"].append(_row("ipopt_pa_warm_options", "ms", "the same with the solvers.ipopt.warm_start options",
                                   [1e3 * v for v in ipopt_warm_seconds(with_warm_ipopt(ctx_pa), repeats * 2)]))
    results["figures"].append(ilqr_row(ctx_pa, repeats * 2))
    for name, warm in (("ipopt_joint_warm", False), ("ipopt_joint_warm_options", True)):
        setting = ("PA + 3 EAs in one problem, T=20, N=20, SE, warm re-solve" if not warm
                   else "the same with the solvers.ipopt.warm_start options")
        results["figures"].append(_row(name, "ms", setting,
                                       [1e3 * v for v in joint_warm_seconds(with_warm_ipopt(ctx) if warm else ctx,
                                                                            max(3, repeats // 2))]))
    results["figures"].append(_row("worker_peak_mb", "MB", "fresh process, one default SE episode",
                                   [worker_peak_mb()]))
    if drawing:
        results["figures"].append(drawing_row(repeats=max(3, repeats // 5)))
    print(f"{'figure':<22}{'median':>9}{'min':>9}{'max':>9}  {'unit':<8}{'numpy':>9}{'ratio':>7}  setting")
    for f in results["figures"]:
        base = (f"{f['numpy_median']:>9.2f}{f['ratio_vs_numpy']:>6.1f}x" if "numpy_median" in f else
                f"{'':>9}{f['ratio_vs_step']:>6.2f}{_ratio_letter(f)}"
                if "ratio_vs_step" in f else
                f"{'':>9}{f['ratio_vs_planning']:>6.2f}p" if "ratio_vs_planning" in f else
                f"{f['ipopt_median']:>9.2f}{f['ratio_vs_ipopt']:>6.2f}i" if "ratio_vs_ipopt" in f else " " * 16)
        print(f"{f['figure']:<22}{f['median']:>9.2f}{f['min']:>9.2f}{f['max']:>9.2f}  {f['unit']:<8}{base}  "
              f"{f['setting']}")
    print("\nratios per pair (u: to the dec_cem_step, k: to the dec_cem_step_k200, l: to the casadi_rollout_lanes), "
          "timed in turn with it: median [quartiles]")
    for f in results["figures"]:
        if "ratio_q1" in f and "ratio_vs_step" in f:
            print(f"  {f['figure']:<30}{f['ratio_vs_step']:.2f}x [{f['ratio_q1']:.2f}, {f['ratio_q3']:.2f}]")
    for f in results["figures"]:
        if "ratio_vs_ipopt" in f:
            print(f"\n{f['figure']}: iLQR / IPOPT per interleaved pair {f['ratio_vs_ipopt']:.3f}x (quartiles "
                  f"{f['ratio_q1']:.3f}-{f['ratio_q3']:.3f}; IPOPT {f['ipopt_median']:.2f} ms in the same pairs); "
                  f"reward iLQR {f['reward']:.9f} ({f['iterations']} it), IPOPT {f['ipopt_reward']:.9f} "
                  f"({f['ipopt_iterations']} it); regret iLQR {f['regret']:.2e}, IPOPT {f['ipopt_regret']:.2e}")
    if breakdown:
        results["breakdown"] = step_breakdown(ctx, repeats)
        results["breakdown_detection"] = step_breakdown(with_prediction(ctx, "detection"), max(3, repeats // 3),
                                                        DETECTION_BREAKDOWN)
        for key, step_name in (("breakdown", "dec_cem_step"), ("breakdown_detection", "dec_cem_step_detection")):
            print(f"\n{'ms/step':>8}{'calls':>7}  part of the {step_name} (timers around each entry point)")
            for r in results[key]:
                n = "" if r["calls_per_step"] is None else f"{r['calls_per_step']:.0f}"
                print(f"{r['ms_per_step']:>8.2f}{n:>7}  {'  ' * r.get('nested', False)}{r['part']}")
    if scaling:
        results["scaling"] = scaling_table(max(3, repeats // 3))
        print(f"\n{'axis':<9}{'value':>7}{'step ms':>10}{'x bench':>9}")
        for r in results["scaling"]:
            print(f"{r['axis']:<9}{r['value']:>7}{r['step_ms']:>10.1f}{r['vs_bench_setting']:>9.2f}")
    write_results(results, json_path, markdown_path, markdown)
    return results


def write_results(results: dict, json_path: str | None, markdown_path: str | None, render) -> None:
    """A bench's results as JSON and, rendered by ``render``, as markdown (each if asked)."""
    if json_path:
        with open(json_path, "w") as fh:
            json.dump(results, fh, indent=2)
    if markdown_path:
        with open(markdown_path, "w") as fh:
            fh.write(render(results))


def _ratio_letter(f: dict) -> str:
    """The printed mark of the row a ratio is to (see the legend under the table)."""
    of = f.get("ratio_of", "")
    return "k" if "k200" in of else "l" if "lanes" in of else "u"


def markdown(results: dict) -> str:
    """The figures (and the scaling table) as the README's markdown tables."""
    m = results["machine"]
    lines = [f"Python {m['python']}, numpy {m['numpy']}.", "",
             "| figure | median | min | max | unit | numpy reference (same run) | ratio |",
             "|---|---|---|---|---|---|---|"]
    for f in results["figures"]:
        ref = (f"{f['numpy_median']:.1f} | {f['ratio_vs_numpy']:.1f}x" if "numpy_median" in f else
               f"- | {f['ratio_vs_step']:.2f}x {f.get('ratio_of', 'dec_cem_step')}" if "ratio_vs_step" in f else
               f"- | {f['ratio_vs_planning']:.2f}x the episode's planning time" if "ratio_vs_planning" in f
               else f"{f['ipopt_median']:.1f} (IPOPT) | {f['ratio_vs_ipopt']:.2f}x IPOPT (quartiles "
               f"{f['ratio_q1']:.2f}-{f['ratio_q3']:.2f}; regret {f['regret']:.1e} vs {f['ipopt_regret']:.1e})"
               if "ratio_vs_ipopt" in f else "- | -")
        if "ratio_vs_step" in f and "ratio_q1" in f:
            ref += f", quartiles {f['ratio_q1']:.2f}-{f['ratio_q3']:.2f}"
        lines.append(f"| {f['figure']} ({f['setting']}) | {f['median']:.1f} | {f['min']:.1f} | {f['max']:.1f} | "
                     f"{f['unit']} | {ref} |")
    for key, step_name in (("breakdown", "dec_cem_step"), ("breakdown_detection", "dec_cem_step_detection")):
        if key in results:
            lines += ["", f"| part of the {step_name} | ms per step | calls per step |", "|---|---|---|"]
            lines += [f"| {'&nbsp;&nbsp;' * r.get('nested', False)}{r['part']} | {r['ms_per_step']:.1f} | "
                      f"{'-' if r['calls_per_step'] is None else format(r['calls_per_step'], '.0f')} |"
                      for r in results[key]]
    if "scaling" in results:
        lines += ["", "| grown | value | step [ms] | x the bench setting |", "|---|---|---|---|"]
        lines += [f"| {r['axis']} | {r['value']} | {r['step_ms']:.1f} | {r['vs_bench_setting']:.2f} |"
                  for r in results["scaling"]]
    return "\n".join(lines) + "\n"
