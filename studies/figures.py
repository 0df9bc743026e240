"""Study figures, drawn from summary rows only (they never run anything); a figure that
names a study's own cells or teams is drawn in that study's module.

Built on :class:`matplotlib.figure.Figure` with an Agg canvas, so using them never
changes pyplot's global state; written by :func:`escortopt.studies.plots.write_file` (to a temporary
name, then renamed into place; a ConfigError naming the file if it cannot be written).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from escortopt.methods import METHOD_STYLE

from .plots import write_file


def save_figure(fig: Figure, path) -> Path:
    """Write the figure as :func:`escortopt.studies.plots.write_file` does (a ConfigError naming the
    file if it cannot be written)."""
    FigureCanvasAgg(fig)
    return write_file(path, lambda p: fig.savefig(p, dpi=150))


def _bars(ax, summary, value, lo, hi, methods, escorts, ylabel):
    width = 0.8 / len(methods)
    for j, m in enumerate(methods):
        rows = [next((r for r in summary if r["method"] == m and r["escorts"] == e), None) for e in escorts]
        x = np.arange(len(escorts)) + (j - (len(methods) - 1) / 2) * width
        v = np.array([np.nan if r is None or r[value] is None else r[value] for r in rows], float)
        err = None
        if lo is not None:
            lo_v = np.array([np.nan if r is None or r[lo] is None else r[lo] for r in rows], float)
            hi_v = np.array([np.nan if r is None or r[hi] is None else r[hi] for r in rows], float)
            err = np.clip(np.vstack([v - lo_v, hi_v - v]), 0, None)  # rounding at p = 0 or 1
        label, color = METHOD_STYLE.get(m, (m, None))
        ax.bar(x, v, width * 0.95, yerr=err, capsize=3, color=color, label=label, edgecolor="black", linewidth=0.5)
    ax.set_xticks(np.arange(len(escorts)), [f"{e} escort{'s' if e > 1 else ''}" for e in escorts])
    ax.set_ylabel(ylabel)
    ax.grid(axis="y", alpha=0.3)


def draw_fig3(summary: list[dict[str, Any]], path, title: str = "") -> Path:
    """Grouped bars like the paper's Fig. 3: failure rate (Wilson 95% intervals), reach
    rate, and median time to goal (interquartile range) per method and team size."""
    methods = [m for m in METHOD_STYLE if any(r["method"] == m for r in summary)]
    escorts = sorted({r["escorts"] for r in summary})
    fig = Figure(figsize=(13, 4.0))
    axes = fig.subplots(1, 3)
    _bars(axes[0], summary, "failure_rate", "failure_lo", "failure_hi", methods, escorts, "PA failure rate (collision)")
    axes[0].set_ylim(0, 1)
    _bars(axes[1], summary, "reach_rate", "reach_lo", "reach_hi", methods, escorts, "PA reach rate")
    axes[1].set_ylim(0, 1.05)
    width = 0.8 / len(methods)
    for j, m in enumerate(methods):  # median time to goal with its interquartile range
        _label, color = METHOD_STYLE.get(m, (m, None))
        for i, e in enumerate(escorts):
            r = next((r for r in summary if r["method"] == m and r["escorts"] == e), None)
            if r is None or r["time_to_goal_median"] is None:
                continue
            x = i + (j - (len(methods) - 1) / 2) * width
            if r["time_to_goal_q25"] is not None:
                axes[2].plot([x, x], [r["time_to_goal_q25"], r["time_to_goal_q75"]], color="black", lw=1.2)
            axes[2].plot(x, r["time_to_goal_median"], "o", color=color, markeredgecolor="black", ms=7)
    axes[2].set_xticks(np.arange(len(escorts)), [f"{e} escort{'s' if e > 1 else ''}" for e in escorts])
    axes[2].set_ylabel("time to goal of reaching PAs [s] (median, IQR)")
    axes[2].grid(axis="y", alpha=0.3)
    n = sorted({r["envs"] for r in summary})
    axes[0].legend(loc="upper right", fontsize=8)
    fig.suptitle(title or f"Fig. 3 -- {'/'.join(map(str, n))} environments per bar; "
                          "blind (no escorts) repeated in each group")
    fig.tight_layout()
    return save_figure(fig, path)


def draw_estimator_bias(rows: list[dict[str, Any]], path) -> Path:
    """Closed-form versus exact avoid probability on real planned PA trajectories:
    scatter of the two probabilities and a histogram of the log bias."""
    closed = np.array([r["log_p_closed"] for r in rows])
    exact = np.array([r["log_p_exact"] for r in rows])
    fig = Figure(figsize=(10, 4.2))
    a, b = fig.subplots(1, 2)
    a.scatter(np.exp(exact), np.exp(closed), s=6, alpha=0.4, color="tab:purple")
    a.plot([0, 1], [0, 1], color="black", lw=0.8)
    a.set_xlabel("exact P_avoid (Gauss-Hermite)")
    a.set_ylabel("closed-form P_avoid")
    a.set_aspect("equal")
    a.set_xlim(0, 1)
    a.set_ylim(0, 1)
    bias = closed - exact
    b.hist(bias, bins=40, color="tab:purple", alpha=0.8)
    b.set_xlabel("log P_closed - log P_exact [nats]")
    b.set_ylabel("planned PA trajectories")
    b.axvline(0, color="black", lw=0.8)
    fig.suptitle(f"Closed form vs exact on {len(rows)} planned PA trajectories "
                 f"(median bias {np.median(bias):.2f} nats)")
    fig.tight_layout()
    return save_figure(fig, path)


def draw_solver_pareto(summary: list[dict[str, Any]], path) -> Path:
    """Reward reached versus wall time per solver (open loop), one panel per role:
    mean regret to the best plan found (reference reward, lower is better) against the
    median solve time; CEM's sample budgets are joined by a line.  A regret of 0 is drawn
    at 1e-6 on the log axis, a dotted line labelled so in a panel that has one."""
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    roles = sorted({r["role"] for r in summary})
    fig = Figure(figsize=(6.5 * len(roles), 6.6))
    axes = np.atleast_1d(fig.subplots(1, len(roles)))
    colors = {"cem": "#2ca02c", "ipopt": "#1f77b4", "scp": "#ff7f0e", "cem+ipopt": "#9467bd", "cma-es": "#8c564b",
              "ilqr": "#bcbd22", "cem+ilqr": "#7f7f7f"}  # not the samplers' colours (SAMPLER_STYLE)
    for ax, role in zip(axes, roles, strict=True):
        rows = [r for r in summary if r["role"] == role and r["mean_regret"] is not None]
        floor = 1e-6  # a regret of 0 is drawn on the floor
        for family in dict.fromkeys(r["family"] for r in rows if r["samples"] is not None):
            budget = sorted((r for r in rows if r["samples"] is not None and r["family"] == family),
                            key=lambda r: r["samples"])
            colour, marker = (colors["cem"], "o") if family == "cem" else SAMPLER_STYLE.get(family, ("grey", "o"))
            ax.plot([r["median_time_ms"] for r in budget], [max(r["mean_regret"], floor) for r in budget],
                    "-" + marker, color=colour, alpha=0.6, ms=4,
                    label=f"{'Dec-CEM' if family == 'cem' else family} at K = "
                          + ", ".join(str(r["samples"]) for r in budget))
            for r in budget[:: max(1, len(budget) - 1)]:  # the ends of each curve
                ax.annotate(f"{r['samples']}", (r["median_time_ms"], max(r["mean_regret"], floor)), fontsize=6,
                            xytext=(3, 3), textcoords="offset points", color=colour)
        for r in rows:
            if r["samples"] is None:
                ax.plot(r["median_time_ms"], max(r["mean_regret"], floor), "s", ms=9,
                        color=colors.get(r["solver"], "black"), markeredgecolor="black",
                        label=f"{r['solver']}: {100 * r['within_tol']:.0f}% within 0.01 of best, "
                              f"{100 * r['success_rate']:.0f}% success")
        ax.set_xscale("log")
        ax.set_yscale("log")
        if any(r["mean_regret"] < floor for r in rows):  # say what the floor stands for
            ax.axhline(floor, color="0.4", lw=0.8, ls=":", zorder=0)
            ax.annotate(f"regret 0 (drawn at {floor:g})", (0.01, floor), xycoords=("axes fraction", "data"),
                        xytext=(0, 3), textcoords="offset points", fontsize=7, color="0.3")
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("median solve time per problem [ms]")
        ax.set_ylabel("mean regret to the best plan found [reference reward]")
        ax.set_title(f"{'PA' if role == 'pa' else 'escort (SE)'} problems ({rows[0]['problems'] if rows else 0})")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=1, frameon=False)
    fig.suptitle("Open loop: every solver on the same problems, scored on one reference reward "
                 "(hard indicator, exact estimator)", fontsize=10)
    fig.subplots_adjust(left=0.08, right=0.98, top=0.9, bottom=0.38, wspace=0.25)  # the legends go below
    return save_figure(fig, path)


def draw_comms(rows: list[dict[str, Any]], path, rounds: int = 2) -> Path:
    """PA failure rate (Wilson 95% bands) against message loss and against delay."""
    fig = Figure(figsize=(12, 4.3))
    a, b = fig.subplots(1, 2)
    blind = next((r for r in rows if r["method"] == "blind"), None)
    for ax, axis, label in ((a, "loss", "independent message loss probability"),
                            (b, "delay", f"message delay [steps of {rounds} rounds + 1 measurement exchange]")):
        for m in ("se", "mi-ucb"):
            other = "delay" if axis == "loss" else "loss"
            pts = sorted((r for r in rows if r["method"] == m and r[other] == 0), key=lambda r: r[axis])
            x = np.array([r[axis] for r in pts], float)
            if axis == "delay":
                x = x / (rounds + 1)
            name, color = METHOD_STYLE[m]
            if m == "mi-ucb":
                color = "#707070"
            ax.plot(x, [r["failure_rate"] for r in pts], "-o", color=color, label=name)
            ax.fill_between(x, [r["failure_lo"] for r in pts], [r["failure_hi"] for r in pts], color=color, alpha=0.15)
        if blind is not None:
            ax.axhline(blind["failure_rate"], color="black", ls="--", lw=1, label="blind (no escorts)")
            ax.axhspan(blind["failure_lo"], blind["failure_hi"], color="black", alpha=0.06)
        ax.set_xlabel(label)
        ax.set_ylabel("PA failure rate (collision)")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")
    n = sorted({r["envs"] for r in rows})
    fig.suptitle(f"Dec-CEM with a degraded channel, 2 escorts ({'/'.join(map(str, n))} environments per point)")
    fig.tight_layout()
    return save_figure(fig, path)


PA_STYLE = {"unicycle": ("unicycle PA", "#9ecae1", ""), "bicycle": ("bicycle PA", "#3182bd", "//")}


def draw_vehicles(summary: list[dict[str, Any]], path) -> Path:
    """Failure rate (Wilson 95% intervals) and median time to goal per method and team size,
    the unicycle PA beside the bicycle PA."""
    cells = sorted({(r["escorts"], r["method"]) for r in summary},
                   key=lambda c: (c[0], list(METHOD_STYLE).index(c[1]) if c[1] in METHOD_STYLE else 9))
    fig = Figure(figsize=(13, 4.2))
    axes = fig.subplots(1, 2)
    x = np.arange(len(cells))
    for j, pa in enumerate(PA_STYLE):
        rows = [next((r for r in summary if (r["escorts"], r["method"]) == c and r["pa_model"] == pa), None)
                for c in cells]
        label, color, hatch = PA_STYLE[pa]
        off = (j - 0.5) * 0.4
        v = np.array([np.nan if r is None else r["failure_rate"] for r in rows])
        err = np.array([[0, 0] if r is None else
                        [r["failure_rate"] - r["failure_lo"], r["failure_hi"] - r["failure_rate"]] for r in rows]).T
        axes[0].bar(x + off, v, 0.38, yerr=np.clip(err, 0, None), capsize=3, color=color, hatch=hatch, label=label,
                    edgecolor="black", linewidth=0.5)
        t = np.array([np.nan if r is None or r["time_to_goal_median"] is None else r["time_to_goal_median"]
                      for r in rows])
        axes[1].plot(x + off, t, "os"[j], color=color, mec="black", ms=7, label=label, ls="none")
    names = [f"{METHOD_STYLE.get(m, (m,))[0]}\n{e} EA" + ("s" if e > 1 else "") for e, m in cells]
    for ax, ylabel in zip(axes, ("PA failure rate (collision)", "median time to goal [s]"), strict=True):
        ax.set_xticks(x, names, fontsize=8)
        ax.set_ylabel(ylabel)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylim(0, 1)
    axes[0].legend(loc="upper right")
    axes[1].set_title("median time to goal of the episodes that reached it", fontsize=9)
    times = [r["time_to_goal_median"] for r in summary if r["time_to_goal_median"] is not None]
    if times:
        axes[1].set_ylim(min(times) - 1.0, max(times) + 1.5)
    axes[1].legend(loc="upper center", ncol=2)
    n = max((r["envs"] for r in summary), default=0)
    fig.suptitle(f"Bicycle PA against unicycle PA, unicycle escorts ({n} environments per cell)")
    fig.tight_layout()
    return save_figure(fig, path)


SAMPLER_STYLE = {"cem": ("#2ca02c", "o"), "icem": ("#d62728", "s"), "mppi": ("#17becf", "^"),
                 "predictive-sampling": ("#e377c2", "D"),
                 # iCEM in one role, Dec-CEM in the other (the PA's role points the triangle left)
                 "pa=icem,ea=cem": ("#7f0000", "<"), "pa=cem,ea=icem": ("#7f0000", ">")}
"""Colour and marker per sampler (apart from the gradient solvers' colours of the solvers figure)."""


MOVING_STYLE = {"mi-ucb": ("MI-UCB", "tab:purple"), "si": ("SI", "tab:orange"), "se": ("SE", "tab:blue"),
                "se-detection": ("SE detection-aware", "tab:cyan")}


def draw_moving(summary: list[dict[str, Any]], path) -> Path:
    """Failure rate (95% CI) against the objects' speed, one panel per team size: each
    method with the motion-aware belief (solid) and the static one (dashed), both from the
    static world's cell at v_obj 0, blind in grey; the pursuer cells (2 pursuers at 1 m/s)
    as open markers at the right."""
    sizes = sorted({r["escorts"] for r in summary if r["escorts"] > 0})
    fig = Figure(figsize=(max(4.6 * len(sizes), 7.0), 5.6))
    axes = np.atleast_1d(fig.subplots(1, max(len(sizes), 1), sharey=True))
    speeds = sorted({r["speed"] for r in summary})
    x_pursuit = (max(speeds) if speeds else 1.0) + 0.35

    def line(ax, rows, color, ls, label, dx):
        rows = sorted(rows, key=lambda r: r["speed"])
        if not rows:
            return
        x = np.array([r["speed"] for r in rows]) + dx
        y = np.array([r["failure_rate"] for r in rows])
        err = [y - [r["failure_lo"] for r in rows], [r["failure_hi"] for r in rows] - y]
        ax.errorbar(x, y, yerr=err, color=color, ls=ls, marker="o", ms=4, capsize=2, lw=1.2, label=label)

    for ax, b in zip(axes, sizes, strict=False):
        plain = [r for r in summary if r["pursuers"] == 0]
        chased = [r for r in summary if r["pursuers"] > 0]
        for belief, ls in (("cv", "-"), ("static", "--")):
            line(ax, [r for r in plain if r["method"] == "blind" and (r["belief"] == belief or r["speed"] == 0)],
                 "grey", ls, f"blind, {belief} belief", -0.024)
        for j, (method, (name, color)) in enumerate(MOVING_STYLE.items()):
            for belief, ls in (("cv", "-"), ("static", "--")):
                # at v_obj 0 the objects stand still and both lines start from the static world's cell
                rows = [r for r in plain if r["escorts"] == b and r["method"] == method
                        and (r["belief"] == belief or r["speed"] == 0)]
                line(ax, rows, color, ls, f"{name}, {belief} belief", 0.012 * (j - 1.5))
        for k, r in enumerate(sorted([r for r in chased if r["escorts"] in (0, b)],
                                     key=lambda r: (r["method"], r["belief"]))):
            color = "grey" if r["method"] == "blind" else MOVING_STYLE[r["method"]][1]
            y = r["failure_rate"]
            ax.errorbar(x_pursuit + 0.03 * k, y, yerr=[[y - r["failure_lo"]], [r["failure_hi"] - y]], color=color,
                        marker="s" if r["belief"] == "cv" else "D", mfc="white", ms=5, capsize=2, lw=1)
        ticks = [*speeds, x_pursuit]
        ax.set_xticks(ticks)
        ax.set_xticklabels([f"{s:g}" for s in speeds] + ["2 pursuers\n(1 m/s)"], fontsize=8)
        n = sorted({r["envs"] for r in summary if r["escorts"] == b})
        ax.set_title(f"{b} escort{'s' if b > 1 else ''} ({'/'.join(map(str, n))} environments)")
        ax.set_xlabel("bound of the objects' initial speed, v_obj [m/s]")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("PA failure rate (95% CI)")
    fig.suptitle("Moving objects: motion-aware belief solid, static dashed\n"
                 "(2 pursuers at 1 m/s: open squares motion-aware, diamonds static)", fontsize=10)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    if len(sizes):
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=7.5, frameon=False)
    return save_figure(fig, path)
