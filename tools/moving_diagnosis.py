"""The moving study's main cell (SE, 1 escort, cv objects at ``v_obj`` 1 m/s, the
motion-aware belief) re-run closed loop and its failing episodes taken apart: a development
instrument that measures what the PA hits and what the escort was doing.  Run from the
repository's root as::

    python tools/moving_diagnosis.py [--envs N] [--workers W] [--out FILE] [--variant NAME]

It builds the cell's run specs with :func:`escortopt.studies.moving.runs` (the study's
environments and seeds, default all 100), runs each with
:func:`escortopt.run_episode`, checks each outcome against the study's store when that
holds the run, prints the figures below for the episodes where the PA collides and for
those where it does not, and draws them in one PNG (default ``out/moving_diagnosis.png``).

Steps are the record's steps (``dynamics.dt`` = 1 s).  Step k's measurements are taken at
the poses of step k, before the robots act; the hit is during the last step K.

1. **The object the PA hits**: the object with the least clearance over step K (the
   episode's own exact check, :func:`escortopt.motion.moving_clearance`).  Its last look:
   the last step with a measurement of it; the age K - that step (s); the distance from the
   nearest escort to the true object at that look; its measurements in the episode; the
   belief at step K: the error |true - mean| (m), the claimed standard deviation
   sqrt(var) (m, per axis) and their ratio; whether the true object was reflected at the
   map's edge between the last look (or the start) and K (a velocity component that changes
   sign within 2 |v| dt + 1 m of the edge), and whether its believed mean is off the map.
   Beside it, the same error ratio of every object within NEAR m of the PA at any step,
   and, for contrast, the hit object and error a static-world reading would give (against
   the objects' start positions, ``EpisodeResult.objects``).
2. **The escorts' distance to the PA**: per episode, the median over its steps of the
   distance of each escort to the PA; the share of escort-steps with the escort more than
   AHEAD_X m ahead of the PA in x; the share of escort-steps off the map (x or y outside
   [0, map_size]).
3. **Fresh knowledge near the PA's path**: at each step k, the objects *near the path*
   are those whose true position comes within NEAR m of the PA's true position at the same
   step j, for some j in k..k+AHEAD steps (the path the PA actually flew, cut at the
   episode's end); such an object is *fresh* when it was measured at some step in
   k-FRESH+1..k (the last FRESH s, now included).  The share is fresh / near, pooled over
   an episode's steps (and over the group's episodes for the pooled figure).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from escortopt.params import Config, ConfigError

NEAR = 5.0
"""Distance to the PA (m) within which an object counts as near its path."""
AHEAD = 5
"""Steps of the PA's coming path (s) that figure 3 looks at."""
FRESH = 3
"""Steps (s, the current one included) within which a measurement counts as fresh."""
AHEAD_X = 20.0
"""Lead of an escort over the PA in x (m) above which it counts as running ahead."""
STORE = "paper_figs/results/moving/results.jsonl.gz"
"""The moving study's committed store (relative to the repository's root)."""
PROTECT_STORE = "paper_figs/results/protect/results.jsonl.gz"
"""The protect study's store (with ``--variant``)."""
OUT = "out/moving_diagnosis.png"


def cell_specs(envs: int, variant: str | None = None):
    """The run specs of the study's main cell on its first ``envs`` environments; with
    ``variant``, the protect study's SE, 1-escort cv cell of that variant."""
    if variant is not None:
        from escortopt.studies import protect

        return [s for s in protect.runs(envs=envs, worlds=("cv-1",), methods=("se",), variants=(variant,),
                                        escorts=(1,)) if s.tags["method"] == "se"]
    from escortopt.studies.moving import runs

    return [s for s in runs(envs=envs, speeds=(1.0,), escorts=(1,), methods=("se",), beliefs=("cv",),
                            pursuers=False) if s.tags["method"] == "se"]


def _reflected(pos: np.ndarray, vel: np.ndarray, lo: int, hi: int, L: float) -> bool:
    """Whether one object's truth (positions, velocities (steps, 2)) was reflected at the map's
    edge between steps lo and hi."""
    for j in range(max(lo, 0), hi):
        flip = vel[j] * vel[j + 1] < 0
        edge = np.minimum(pos[j + 1], L - pos[j + 1]) < 2 * np.abs(vel[j]) + 1.0
        if (flip & edge).any():
            return True
    return False


def diagnose(result) -> dict[str, Any]:
    """The figures of one finished episode (module docstring)."""
    from escortopt.motion import moving_clearance
    from escortopt.problem import Team

    cfg = result.config
    team = Team.from_config(cfg)
    pa, eas = team.principals[0], list(team.escorts)
    L = cfg.scenario.map_size
    K = len(result.times) - 1
    poses = np.array(result.poses)  # (K+1, R, 3)
    truth = np.array(result.true_positions)  # (K+1, N, 2)
    vel = np.array(result.true_velocity)
    counts = np.array(result.object_measurements)  # (K+1, N)
    mean, var = np.array(result.belief_mean), np.array(result.belief_var)
    # positions after the last step too: the path of figure 3
    pa_path = np.vstack([poses[:, pa, :2], result.final_poses[pa, :2][None]])
    obj_path = np.vstack([truth, result.final_true_positions[None]])
    out: dict[str, Any] = {"seed": cfg.seed, "outcome": result.outcome, "steps": K + 1}

    # 2. escorts against the PA
    esc = poses[:, eas, :2]  # (K+1, E, 2)
    d = np.linalg.norm(esc - poses[:, pa, None, :2], axis=-1)
    out["escort_pa_median"] = float(np.median(d))
    out["escort_ahead_share"] = float(np.mean(esc[..., 0] - poses[:, pa, None, 0] > AHEAD_X))
    out["escort_off_map_share"] = float(np.mean(((esc < 0) | (esc > L)).any(-1)))
    out["escort_pa_distance"] = d.min(1).tolist()  # per step, the nearest escort
    out["escort_lead_x"] = (esc[..., 0] - poses[:, pa, None, 0]).max(1).tolist()

    # 3. fresh knowledge near the coming path
    n_steps = len(pa_path)
    dist = np.linalg.norm(obj_path - pa_path[:, None, :], axis=-1)  # (K+2, N)
    near_n, fresh_n = [], []
    for k in range(K + 1):
        near = (dist[k:min(k + AHEAD + 1, n_steps)] < NEAR).any(0)
        fresh = counts[max(k - FRESH + 1, 0):k + 1].sum(0) > 0
        near_n.append(int(near.sum()))
        fresh_n.append(int((near & fresh).sum()))
    out["near"], out["fresh"] = near_n, fresh_n

    # beside 1: the belief's error ratio of every object near the PA
    near_now = dist[: K + 1] < NEAR
    ratio = np.sqrt(((truth - mean) ** 2).sum(-1)) / np.sqrt(var)
    out["near_ratio"] = ratio[near_now].tolist()
    out["belief_off_map_share"] = float(np.mean(((mean < 0) | (mean > L)).any(-1)))
    out["speed_median"] = float(np.median(np.linalg.norm(vel, axis=-1)))

    if result.outcome == "collided":
        model, x, u = team.models[pa], result.states[K][pa], result.controls[K][pa]

        def path(s):
            return np.array([model.step(x, u, float(t))[:2] if t > 0 else x[:2] for t in s])

        clear = moving_clearance(path, truth[K], result.final_true_positions, cfg.dynamics.dt,
                                 cfg.task.collision_radius)
        i = int(np.argmin(clear))
        looked = np.nonzero(counts[:, i])[0]
        hit: dict[str, Any] = {"object": i, "measurements": int(counts[:, i].sum()),
                               "error": float(np.linalg.norm(truth[K, i] - mean[K, i])),
                               "std": float(np.sqrt(var[K, i])),
                               "speed": float(np.linalg.norm(vel[K, i])),
                               "belief_off_map": bool(((mean[K, i] < 0) | (mean[K, i] > L)).any())}
        hit["ratio"] = hit["error"] / hit["std"]
        if len(looked):
            m = int(looked[-1])
            hit.update(last_look=m, age=K - m,
                       look_distance=float(np.linalg.norm(poses[m, eas, :2] - truth[m, i], axis=-1).min()),
                       pa_distance_at_look=float(np.linalg.norm(poses[m, pa, :2] - truth[m, i])))
        else:
            hit.update(last_look=None, age=None, look_distance=None, pa_distance_at_look=None)
        hit["reflected"] = _reflected(truth[:, i], vel[:, i], int(looked[-1]) if len(looked) else 0, K, L)
        # a static-world reading, for contrast: the object nearest the step against the objects'
        # start positions (``EpisodeResult.objects``), its error against that position
        j = int(np.argmin(model.clearance(x, u, cfg.dynamics.dt, result.objects)))
        hit.update(start_object=j, start_error=float(np.linalg.norm(mean[K, j] - result.objects[j])),
                   start_std=float(np.sqrt(var[K, j])))
        out["hit"] = hit
    return out


def _run(spec_dict: dict[str, Any]) -> dict[str, Any]:
    """Worker: one spec run and diagnosed."""
    from escortopt import run_episode
    from escortopt.solvers import team_planner

    t0 = time.perf_counter()
    cfg = Config.from_dict(spec_dict["config"])
    result = run_episode(cfg, team_planner(spec_dict["solver"]))
    return {**diagnose(result), "key": spec_dict["key"], "env": spec_dict["tags"]["env"],
            "wall_s": time.perf_counter() - t0}


def _init() -> None:
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    os.environ["OMP_NUM_THREADS"] = "1"


def run_cell(envs: int, workers: int = 2, variant: str | None = None) -> list[dict[str, Any]]:
    """Every episode of the cell on its first ``envs`` environments, diagnosed, in env order."""
    specs = [s.to_dict() for s in cell_specs(envs, variant)]
    if workers <= 1:
        return [_run(s) for s in specs]
    with ProcessPoolExecutor(workers, initializer=_init) as pool:
        return list(pool.map(_run, specs))


def _med(values) -> float | None:
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def _q(values, q: float) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.quantile(values, q)) if values else None


def _fmt(v, spec=".2f") -> str:
    return "-" if v is None else format(v, spec)


def _share(eps) -> tuple[float | None, float | None]:
    """Pooled fresh / near over the episodes' steps and the median of the episodes' shares."""
    near, fresh = sum(sum(e["near"]) for e in eps), sum(sum(e["fresh"]) for e in eps)
    per = [sum(e["fresh"]) / sum(e["near"]) for e in eps if sum(e["near"])]
    return (fresh / near if near else None), _med(per)


def report(eps: list[dict[str, Any]]) -> list[str]:
    """The printed tables."""
    hits = [e for e in eps if e["outcome"] == "collided"]
    rest = [e for e in eps if e["outcome"] != "collided"]
    lines = [f"{len(eps)} episodes: {len(hits)} collided, "
             f"{sum(e['outcome'] == 'reached' for e in eps)} reached, {sum(e['outcome'] == 'timeout' for e in eps)} "
             f"timed out", ""]
    h = [e["hit"] for e in hits]
    seen = [x for x in h if x["last_look"] is not None]
    lines += ["1. the object the PA hits (collided episodes)",
              f"  never measured                      {len(h) - len(seen)} of {len(h)}",
              f"  measurements of it, median          {_fmt(_med([x['measurements'] for x in seen]), '.0f')} "
              f"(among the measured)",
              f"  age of the last look, s             median {_fmt(_med([x['age'] for x in seen]), '.0f')} "
              f"[{_fmt(_q([x['age'] for x in seen], .25), '.0f')}, {_fmt(_q([x['age'] for x in seen], .75), '.0f')}]",
              f"  escort-object distance at that look median {_fmt(_med([x['look_distance'] for x in seen]), '.1f')} m "
              f"[{_fmt(_q([x['look_distance'] for x in seen], .25), '.1f')}, "
              f"{_fmt(_q([x['look_distance'] for x in seen], .75), '.1f')}]",
              f"  PA-object distance at that look     median "
              f"{_fmt(_med([x['pa_distance_at_look'] for x in seen]), '.1f')} m",
              f"  belief error at the hit             median {_fmt(_med([x['error'] for x in h]), '.1f')} m "
              f"(measured: {_fmt(_med([x['error'] for x in seen]), '.1f')} m)",
              f"  claimed std at the hit              median {_fmt(_med([x['std'] for x in h]), '.1f')} m "
              f"(measured: {_fmt(_med([x['std'] for x in seen]), '.1f')} m)",
              f"  error / std at the hit              median {_fmt(_med([x['ratio'] for x in h]))} "
              f"(measured: {_fmt(_med([x['ratio'] for x in seen]))}); share > 2: "
              f"{_fmt(np.mean([x['ratio'] > 2 for x in h]) if h else None)}",
              f"  reflected at the edge since the look {sum(x['reflected'] for x in h)} of {len(h)}; "
              f"believed mean off the map: {sum(x['belief_off_map'] for x in h)}",
              f"  its true speed at the hit           median {_fmt(_med([x['speed'] for x in h]))} m/s",
              f"  against the objects' start positions (a static reading): the same object "
              f"{sum(x['start_object'] == x['object'] for x in h)} of {len(h)}, error median "
              f"{_fmt(_med([x['start_error'] for x in h]), '.1f')} m, "
              f"std {_fmt(_med([x['start_std'] for x in h]), '.1f')} m",
              ""]
    lines += [f"{'':38}{'collided':>10}{'not':>10}"]

    def row(name, f, spec=".2f"):
        lines.append(f"{name:38}{_fmt(f(hits), spec):>10}{_fmt(f(rest), spec):>10}")

    row(f"error / std of objects within {NEAR:g} m", lambda es: _med([v for e in es for v in e["near_ratio"]]))
    row("  its share > 2", lambda es: float(np.mean([v > 2 for e in es for v in e["near_ratio"]]))
        if any(e["near_ratio"] for e in es) else None)
    row("steps, median", lambda es: _med([e["steps"] for e in es]), ".0f")
    row("   first quartile", lambda es: _q([e["steps"] for e in es], .25), ".0f")
    row("   third quartile", lambda es: _q([e["steps"] for e in es], .75), ".0f")
    row("true object speed, median m/s", lambda es: _med([e["speed_median"] for e in es]))
    row("2. escort-PA distance, median m", lambda es: _med([e["escort_pa_median"] for e in es]), ".1f")
    row(f"   share of steps > {AHEAD_X:g} m ahead in x", lambda es: _mean([e["escort_ahead_share"] for e in es]))
    row("   share of steps off the map", lambda es: _mean([e["escort_off_map_share"] for e in es]))
    row("   escort-PA distance at the last step", lambda es: _med([e["escort_pa_distance"][-1] for e in es]), ".1f")
    row(f"   same over the first {min_steps(hits)} steps", lambda es: _med(
        [v for e in es for v in e["escort_pa_distance"][:min_steps(hits)]]), ".1f")
    row("3. near objects fresh (pooled)", lambda es: _share(es)[0])
    row("   median of the episodes' shares", lambda es: _share(es)[1])
    row(f"   pooled over the first {min_steps(hits)} steps", lambda es: _share(
        [{**e, "near": e["near"][:min_steps(hits)], "fresh": e["fresh"][:min_steps(hits)]} for e in es])[0])
    row("   near objects a step, mean", lambda es: _mean([v for e in es for v in e["near"]]))
    row("believed means off the map, object-steps", lambda es: _mean([e["belief_off_map_share"] for e in es]), ".3f")
    return lines


def min_steps(hits) -> int:
    """The median length of the collided episodes: the window the groups are also compared on."""
    return int(_med([e["steps"] for e in hits]) or 10)


def _mean(values) -> float | None:
    return float(np.mean(values)) if len(values) else None


def draw(eps: list[dict[str, Any]], path: str | Path) -> None:
    """One PNG of four panels: the hit objects' error against claimed std (beside the near
    objects'), the age and distance of their last look, the escort's lead over the PA in x
    over time, and the fresh share of near objects over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hits = [e for e in eps if e["outcome"] == "collided"]
    rest = [e for e in eps if e["outcome"] != "collided"]
    fig, ax = plt.subplots(2, 2, figsize=(11, 8.5))
    a = ax[0, 0]
    # the near objects' error ratio, both groups, as distributions; the hit objects' ratio on top
    bins = np.linspace(0, 5, 26)
    for es, colour, name in ((rest, "tab:blue", f"objects within {NEAR:g} m, not collided"),
                             (hits, "tab:red", f"objects within {NEAR:g} m, collided")):
        v = np.clip([x for e in es for x in e["near_ratio"]], 0, 5)
        if len(v):
            a.hist(v, bins, density=True, histtype="step", color=colour, label=name)
    hr = np.clip([e["hit"]["ratio"] for e in hits], 0, 5)
    a.hist(hr, bins, density=True, alpha=0.35, color="k", label="the hit object at the hit")
    a.axvline(np.sqrt(2 * np.log(2)), color="grey", ls=":", lw=1)
    a.set(xlabel="belief error / claimed std (clipped at 5; dotted: the consistent median)", ylabel="density",
          title="1. belief error against its claimed std")
    a.legend(fontsize=8)

    a = ax[0, 1]
    seen = [e["hit"] for e in hits if e["hit"]["last_look"] is not None]
    never = [e["hit"] for e in hits if e["hit"]["last_look"] is None]
    sc = a.scatter([x["age"] for x in seen], [x["look_distance"] for x in seen], c=[x["ratio"] for x in seen],
                   cmap="viridis", vmin=0, vmax=4, s=36, edgecolor="k", lw=0.4)
    fig.colorbar(sc, ax=a, label="error / std at the hit")
    a.set(xlabel="age of the hit object's last look at the hit (s)",
          ylabel="escort-object distance at that look (m)",
          title=f"1. the hit object's last look ({len(never)} of {len(hits)} never measured)")

    a = ax[1, 0]
    for es, colour in ((rest, "tab:blue"), (hits, "tab:red")):
        for e in es:
            a.plot(e["escort_lead_x"], color=colour, lw=0.7, alpha=0.6)
    a.axhline(AHEAD_X, color="k", ls="--", lw=1)
    a.plot([], [], color="tab:red", label="collided")
    a.plot([], [], color="tab:blue", label="not collided")
    a.set(xlabel="step (s)", ylabel="escort x - PA x (m)", title="2. the escort's lead over the PA in x")
    a.legend(fontsize=8)

    a = ax[1, 1]
    width = 5
    top = max(e["steps"] for e in eps)
    edges = np.arange(0, top + width, width)
    for es, colour, name in ((rest, "tab:blue", "not collided"), (hits, "tab:red", "collided")):
        near = np.zeros(len(edges) - 1)
        fresh = np.zeros(len(edges) - 1)
        for e in es:
            for k, (n, f) in enumerate(zip(e["near"], e["fresh"], strict=True)):
                near[k // width] += n
                fresh[k // width] += f
        ok = near > 0
        a.plot(edges[:-1][ok] + width / 2, fresh[ok] / near[ok], "o-", color=colour, label=name)
    a.set(xlabel="step (s), 5 s bins", ylabel=f"share of near objects measured in the last {FRESH} s", ylim=(0, 1),
          title=f"3. fresh knowledge near the PA's next {AHEAD} s of path")
    a.legend(fontsize=8)
    fig.suptitle(f"moving study, SE, 1 escort, v_obj 1 m/s, motion-aware belief: {len(hits)} of {len(eps)} collided")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _check_store(eps: list[dict[str, Any]], store: str) -> str:
    """One line: how many re-run outcomes match the study's stored records of the same key."""
    if not Path(store).is_file():
        return f"(no store at {store}: outcomes not checked)"
    from escortopt.studies.store import ResultStore

    recs = ResultStore(store).latest()
    have = [e for e in eps if e["key"] in recs and recs[e["key"]].get("status") == "ok"]
    same = sum(recs[e["key"]]["outcome"] == e["outcome"] and recs[e["key"]]["steps"] == e["steps"] for e in have)
    return f"outcome and steps as stored in {store}: {same} of {len(have)} (of {len(eps)} run)"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="re-run the moving study's SE, 1-escort, 1 m/s, motion-aware cell "
                                                 "and print what its failing episodes show (module docstring)")
    parser.add_argument("--envs", type=int, default=100, help="environments (default: 100, the study's own)")
    parser.add_argument("--workers", type=int, default=2, help="processes (default: 2)")
    parser.add_argument("--out", default=OUT, help=f"the PNG (default: {OUT})")
    parser.add_argument("--store", default=None, help=f"the study's store the outcomes are checked on "
                                                      f"(default: {STORE}, or {PROTECT_STORE} with --variant)")
    parser.add_argument("--variant", default=None, help="a variant of escortopt study protect (its SE, 1-escort cv "
                                                        "cell) in place of the moving study's main cell")
    args = parser.parse_args(argv)
    if args.store is None:
        args.store = STORE if args.variant is None else PROTECT_STORE
    try:
        if args.envs < 1:
            raise ConfigError(f"--envs must be an integer >= 1, got {args.envs}")
        if args.workers < 1:
            raise ConfigError(f"--workers must be an integer >= 1, got {args.workers}")
        t0 = time.perf_counter()
        from escortopt.studies import protect

        if args.variant is not None and args.variant not in protect.VARIANTS:
            raise ConfigError(f"--variant must be one of {', '.join(protect.VARIANTS)}, got {args.variant!r}")
        eps = run_cell(args.envs, args.workers, args.variant)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print("\n".join(report(eps)))
    print()
    print(_check_store(eps, args.store))
    print(f"wall time {time.perf_counter() - t0:.0f} s; "
          f"median episode {statistics.median(e['wall_s'] for e in eps):.1f} s")
    draw(eps, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
