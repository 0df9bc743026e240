"""Figures of recorded episodes, drawn from the plain ``episode.json`` dict only.

Nothing here re-runs an episode: every function reads the dict produced by
:meth:`escortopt.EpisodeResult.to_dict`.  Panels follow the paper's Fig. 4: the belief as a
red heat-map (sum of the objects' isotropic Gaussian densities, normalised to its
maximum), the goal as a green heat-map with its radius circle, true objects as black 'x'
with a collision-radius circle, path histories (PAs green, escorts blue) and a triangle
oriented by heading at each robot's current pose.

A *frame index* ``k`` runs over ``0 .. steps``: ``k < steps`` is the state at the start of
step ``k`` (time ``k * dt``); ``k == steps`` is the final state (after the last step, with
the belief of the last recorded step).

Figures are built on :class:`matplotlib.figure.Figure` with an Agg canvas, so importing or
using this module never changes pyplot's global state.  Every file is written by
:func:`write_file`: to a temporary name, then renamed into place; one that cannot be written
(a full disk) is a ConfigError naming it.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.colors import LinearSegmentedColormap, PowerNorm
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon, Rectangle

from escortopt.params import ConfigError

PA_COLOR, EA_COLOR = "tab:green", "tab:blue"
ESCORT_COLORS = ("tab:blue", "tab:purple", "tab:orange", "tab:cyan", "tab:brown", "tab:pink", "tab:olive", "tab:gray")
"""The escorts' colours in an episode figure, escort 1 first (then again from the start);
none is the PAs' green, the belief's red or the objects' black."""
_REDS = LinearSegmentedColormap.from_list("belief", [(1, 0.2, 0.2, 0), (0.9, 0, 0, 0.9)])
_GREENS = LinearSegmentedColormap.from_list("goal", [(0, 0.6, 0, 0), (0, 0.6, 0, 0.45)])


# ---------------------------------------------------------------------------- data helpers


def n_frames(episode: dict) -> int:
    """Number of frame indices: one per recorded step plus the final state."""
    return len(episode["record"]["poses"]) + 1


def frame_time(episode: dict, k: int) -> float:
    """Time (s) of frame ``k``; the final frame is one ``dt`` after the last step."""
    times = episode["record"]["time"]
    if k < len(times):
        return float(times[k])
    dt = float(episode["parameters"]["dynamics"]["dt"])
    return float(times[-1]) + dt if times else 0.0


def pose_history(episode: dict, k: int) -> np.ndarray:
    """Poses (k+1, R, 3) of frames ``0 .. k``; ``k == len(poses)`` appends the final poses."""
    rec = episode["record"]
    poses = np.asarray(rec["poses"], dtype=float).reshape(len(rec["poses"]), -1, 3)
    if not 0 <= k <= len(poses):
        raise IndexError(f"frame {k} outside 0..{len(poses)}")
    if k < len(poses):
        return poses[:k + 1]
    final = rec.get("final_poses")
    if final is None:
        return poses
    return np.concatenate([poses, np.asarray(final, dtype=float)[None]], axis=0)


def goals(episode: dict) -> np.ndarray:
    """The PAs' goals (A, 2): the scenario goal offset in y as in ``Team.from_config``."""
    sc = episode["parameters"]["scenario"]
    a = int(sc.get("n_principals", 1))
    offsets = (np.arange(a) - (a - 1) / 2) * float(sc.get("principal_spacing", 0.0))
    return np.array([(sc["goal"][0], sc["goal"][1] + o) for o in offsets], dtype=float)


def _grid(episode: dict, n: int) -> tuple[np.ndarray, np.ndarray, float]:
    size = float(episode["parameters"]["scenario"]["map_size"])
    c = (np.arange(n) + 0.5) * size / n
    return np.stack(np.meshgrid(c, c), axis=-1), c, size  # (n, n, 2), rows = y


def belief_heatmap(episode: dict, k: int, n: int = 200, min_std: float | None = None) -> np.ndarray:
    """Belief density (n, n) at frame ``k`` (rows = y), normalised to max 1.

    Sum over objects of N(mean_i, var_i I).  For display only, each standard deviation is
    floored at ``min_std`` (default: 1% of the map, at least one grid cell), so a
    well-localised object stays a visible blob instead of a sub-pixel spike.

    The isotropic Gaussian is separable, exp(-(dx^2 + dy^2) / 2v) = exp(-dx^2 / 2v)
    exp(-dy^2 / 2v), so the sum over objects is one matrix product of the objects' (N, n)
    factors along y and along x: N x 2n exponentials and an (n, N) (N, n) product instead
    of N x n^2 exponentials over (n, n, N) temporaries.  Nothing is cut off: the map is the
    direct sum at every cell up to floating-point rounding (tested to 1e-12 of the maximum
    against the direct sum), 2,000 objects on the 200 x 200 grid in milliseconds.
    """
    rec = episode["record"]
    if not rec["belief_mean"]:
        return np.zeros((n, n))
    j = min(k, len(rec["belief_mean"]) - 1)
    mean = np.asarray(rec["belief_mean"][j], dtype=float).reshape(-1, 2)
    var = np.asarray(rec["belief_var"][j], dtype=float).reshape(-1)
    _, c, size = _grid(episode, n)
    floor = max(size / n, 0.01 * size) if min_std is None else min_std
    var = np.maximum(var, floor ** 2)[:, None]
    gx = np.exp(-(c[None, :] - mean[:, :1]) ** 2 / (2 * var))  # (N, n), columns = x
    gy = np.exp(-(c[None, :] - mean[:, 1:]) ** 2 / (2 * var)) / (2 * np.pi * var)  # (N, n), rows = y
    dens = gy.T @ gx
    peak = dens.max() if dens.size else 0.0
    return dens / peak if peak > 0 else dens


def goal_heatmap(episode: dict, n: int = 200) -> np.ndarray:
    """Goal map (n, n): max over goals of exp(-|x - d|^2 / (2 r^2)), r = goal radius."""
    xy, _, _ = _grid(episode, n)
    r = float(episode["parameters"]["task"]["goal_radius"])
    d2 = ((xy[:, :, None, :] - goals(episode)[None, None]) ** 2).sum(-1)
    return np.exp(-d2 / (2 * r * r)).max(-1)


def frame_at_time(episode: dict, t: float) -> tuple[int, bool]:
    """Frame whose time is closest to and not after ``t``, and whether the episode ended before ``t``."""
    last = n_frames(episode) - 1
    for k in range(last, -1, -1):
        if frame_time(episode, k) <= t + 1e-9:
            return k, k == last and frame_time(episode, last) < t - 1e-9
    return 0, False


# ---------------------------------------------------------------------------- drawing


def _triangle(x: float, y: float, th: float, size: float) -> np.ndarray:
    """Isosceles triangle pointing along heading ``th``, centred on (x, y)."""
    local = np.array([[1.0, 0.0], [-0.6, 0.55], [-0.6, -0.55]]) * size
    c, s = np.cos(th), np.sin(th)
    return local @ np.array([[c, s], [-s, c]]) + (x, y)


VIEW_MARGIN = 0.05
"""Objects farther outside a panel's view than the collision radius plus this fraction of
the view's larger side are not drawn (see :func:`_draw_objects`)."""


def _in_view(points: np.ndarray, view, margin: float) -> np.ndarray:
    """Mask of the points (M, 2) within ``margin`` of the box ``view`` = (x0, x1, y0, y1)
    (either order of each pair)."""
    x0, x1 = sorted(view[:2])
    y0, y1 = sorted(view[2:])
    x, y = points[:, 0], points[:, 1]
    return (x >= x0 - margin) & (x <= x1 + margin) & (y >= y0 - margin) & (y <= y1 + margin)


def _draw_objects(ax, objs: np.ndarray, rc: float, view) -> None:
    """True objects: a black collision-radius circle and a black 'x' each, the circles as
    one :class:`~matplotlib.collections.EllipseCollection` in data units and the markers as
    one line of markers, whatever the number of objects.

    Only objects within ``rc + VIEW_MARGIN x`` (the view's larger side) of the view are
    drawn.  Nothing that could show is left out: such a circle is more than its radius
    plus the margin away, and an 'x' (5 pt with a 1.2 pt stroke) reaches at most 3.1 pt
    from its centre along either axis, under 5% of any panel at least 62 pt (0.9 in)
    across.
    """
    x0, x1, y0, y1 = view
    objs = objs[_in_view(objs, view, rc + VIEW_MARGIN * max(abs(x1 - x0), abs(y1 - y0)))]
    ax.add_collection(EllipseCollection(2 * rc, 2 * rc, 0.0, units="xy", offsets=objs,
                                        offset_transform=ax.transData, facecolors="none", edgecolors="black",
                                        linewidths=0.8, zorder=3), autolim=False)
    ax.plot(objs[:, 0], objs[:, 1], "x", color="black", ms=5, mew=1.2, zorder=3)


def object_positions(episode: dict, step: int) -> np.ndarray:
    """The true objects (N, 2) at frame ``step``: where they stand, or in a moving world
    (``record.true_positions``) where they are then (the last recorded step for the final frame)."""
    rec = episode["record"]
    moving = rec.get("true_positions")
    if moving:
        return np.asarray(moving[min(step, len(moving) - 1)], dtype=float).reshape(-1, 2)
    return np.asarray(rec["true_objects"], dtype=float).reshape(-1, 2)


def _draw_tracks(ax, episode: dict, step: int) -> None:
    """In a moving world, each object's true track up to ``step`` (thin black) and its
    believed mean's (thin red, dashed)."""
    rec = episode["record"]
    if not rec.get("true_positions"):
        return
    j = min(step, len(rec["true_positions"]) - 1) + 1
    for key, style in (("true_positions", dict(color="black", lw=0.7, alpha=0.6)),
                       ("belief_mean", dict(color="firebrick", lw=0.7, ls="--", alpha=0.8))):
        tracks = np.asarray(rec[key][:j], dtype=float)  # (j, N, 2)
        if tracks.size:
            ax.add_collection(LineCollection(list(np.transpose(tracks, (1, 0, 2))), zorder=3, **style), autolim=False)


def episode_view(episode: dict, reach: float = 0.25, margin: float = 0.04) -> tuple[float, float, float, float]:
    """The view (xmin, xmax, ymin, ymax) of an episode figure: the map, widened on each side
    to hold every robot's whole path plus ``margin`` x map_size, but never more than
    ``reach`` x map_size beyond the map's edge (a path that goes farther is marked where it
    leaves, :func:`_mark_exits`), so the map keeps most of each panel."""
    size = float(episode["parameters"]["scenario"]["map_size"])
    xy = pose_history(episode, n_frames(episode) - 1)[:, :, :2].reshape(-1, 2)
    lo = np.clip(xy.min(0) - margin * size, -reach * size, 0.0) if xy.size else np.zeros(2)
    hi = np.clip(xy.max(0) + margin * size, size, (1 + reach) * size) if xy.size else np.full(2, size)
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def _mark_exits(ax, path: np.ndarray, view, color) -> None:
    """Where the path (T, 2) leaves the box ``view``: an outward triangle in the robot's
    colour on the edge it crosses, labelled with the farthest coordinate the path reaches
    outside before it comes back (or ends), e.g. 'x = 163 m'."""
    x0, x1 = sorted(view[:2])
    y0, y1 = sorted(view[2:])
    lo, hi = np.array([x0, y0]), np.array([x1, y1])
    inside = np.all((path >= lo) & (path <= hi), axis=1)
    t = 1
    while t < len(path):
        if not (inside[t - 1] and not inside[t]):
            t += 1
            continue
        a, b = path[t - 1], path[t]
        d = b - a
        with np.errstate(divide="ignore", invalid="ignore"):  # the fraction of the step to each edge it crosses
            f = np.where(d > 0, (hi - a) / d, np.where(d < 0, (lo - a) / d, np.inf))
        axis = int(np.argmin(f))
        edge = a + min(float(f[axis]), 1.0) * d
        end = t
        while end < len(path) and not inside[end]:
            end += 1
        run = path[t:end, axis]
        far = float(run.max() if d[axis] > 0 else run.min())
        marker = (">" if d[axis] > 0 else "<") if axis == 0 else ("^" if d[axis] > 0 else "v")
        ax.plot(*edge, marker, color=color, mec="black", mew=0.6, ms=7, zorder=8, clip_on=False)
        offset = {">": (-4, 6), "<": (4, 6), "^": (6, -9), "v": (6, 4)}[marker]
        ax.annotate(f"{'xy'[axis]} = {far:.0f} m", edge, xytext=offset, textcoords="offset points", fontsize=8,
                    color=color, ha="right" if marker == ">" else "left", zorder=8,
                    bbox=dict(boxstyle="round,pad=0.1", fc="white", ec="none", alpha=0.7))
        t = end + 1


def draw_panel(ax, episode: dict, step: int, *, extent=None, grid: int = 200, title: str | None = None,
               gamma: float = 0.5, colors=None, exits: bool = False):
    """Draw one Fig. 4 panel of frame ``step`` on ``ax``.

    Belief (red heat-map) and goal (green heat-map and radius circle) underneath; true
    objects as black 'x' with a collision-radius circle; path histories up to ``step``
    (PAs green, escorts blue, or ``colors``: one per robot) and an oriented triangle at each
    current pose; title 't = ... s' (or ``title``).  ``extent`` = (xmin, xmax, ymin, ymax)
    overrides the map limits [0, map_size]^2; objects outside it are not drawn
    (:func:`_draw_objects`).  With ``exits``, the map's edge is outlined (dotted grey) and
    every place a path leaves the view is marked on its edge (:func:`_mark_exits`).  The
    belief colour scale is a power law (``gamma``; 1 = linear) so that still-uncertain
    objects, whose peak density is far below the maximum, show.
    """
    p = episode["parameters"]
    size = float(p["scenario"]["map_size"])
    img_extent = (0.0, size, 0.0, size)
    ax.imshow(goal_heatmap(episode, grid), origin="lower", extent=img_extent, cmap=_GREENS,
              vmin=0, vmax=1, interpolation="bilinear", zorder=0)
    ax.imshow(belief_heatmap(episode, step, grid), origin="lower", extent=img_extent, cmap=_REDS,
              norm=PowerNorm(gamma, vmin=0, vmax=1), interpolation="bilinear", zorder=1)
    for g in goals(episode):
        ax.add_patch(Circle(g, p["task"]["goal_radius"], fill=False, ec="darkgreen", lw=1.2, ls="--", zorder=2))
    view = tuple(extent) if extent else (0.0, size, 0.0, size)
    _draw_objects(ax, object_positions(episode, step), float(p["task"]["collision_radius"]), view)
    _draw_tracks(ax, episode, step)
    hist = pose_history(episode, step)
    tri = 0.03 * size
    for r, role in enumerate(episode["roles"]):
        pa = role == "pa"  # PAs drawn above escorts (they all start at the same pose)
        color = colors[r] if colors is not None else PA_COLOR if pa else EA_COLOR
        ax.plot(hist[:, r, 0], hist[:, r, 1], "-", color=color, lw=1.6, alpha=0.9, zorder=5 if pa else 4)
        x, y, th = hist[-1, r]
        ax.add_patch(Polygon(_triangle(x, y, th, tri), closed=True, fc=color, ec="black", lw=0.7,
                             zorder=7 if pa else 6))
        if exits:
            _mark_exits(ax, hist[:, r, :2], view, color)
    if exits:
        ax.add_patch(Rectangle((0.0, 0.0), size, size, fill=False, ec="0.45", lw=0.8, ls=":", zorder=2))
    ax.set_xlim(*(extent[:2] if extent else (0, size)))
    ax.set_ylim(*(extent[2:] if extent else (0, size)))
    ax.set_aspect("equal")
    ax.set_title(title if title is not None else f"t = {frame_time(episode, step):g} s", fontsize=10)
    ax.tick_params(labelsize=7)
    return ax


def _describe(episode: dict) -> str:
    ttg = episode.get("time_to_goal")
    clr = episode.get("min_clearance")
    clr_s = f"{clr:.2f} m" if isinstance(clr, (int, float)) and np.isfinite(clr) else "n/a"
    models = sorted({(r, m["model"]) for r, m in zip(episode["roles"], episode.get("robots", []), strict=False)},
                    key=lambda rm: rm[0] != "pa")  # (records before 0.2 have no "robots": none shown)
    robots = " | " + ", ".join(f"{'PA' if r == 'pa' else 'escorts'}: {m}" for r, m in models) if models else ""
    return (f"{episode['method']}{robots} | escorts={episode['escorts']} | seed={episode['seed']}\n"
            f"{episode['outcome']} | time to goal={'n/a' if ttg is None else f'{ttg:g} s'} | "
            f"min clearance={clr_s}")


class FileWriteError(ConfigError, OSError):
    """A file that cannot be written: a :class:`~escortopt.params.ConfigError` naming it (one
    line on the command line) that is also the OSError it was (its ``errno``, ``strerror``
    and ``filename``), for a caller that handles those (:func:`escortopt.studies.files.write_outputs`)."""

    def __str__(self) -> str:
        return str(self.args[0])  # the message, not OSError's "[Errno ...] ..." of the attributes


def write_file(path, write: Callable[[Path], object], what: str = "figure") -> Path:
    """Write the file ``path`` (and its directory) with ``write(tmp)``: to a hidden temporary
    name beside it that keeps its suffix (the writers choose the format by it), then renamed
    into place, so that a failed write never leaves a torn file and the previous file stays
    whole until the new one replaces it.  An OSError (a full disk, a directory that cannot
    be created) is a :class:`FileWriteError` naming the file (the command line's one line
    ``error: ...``, exit status 2)."""
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{path.suffix}")
        tmp = Path(name)
        try:
            umask = os.umask(0)
            os.umask(umask)
            os.fchmod(fd, 0o666 & ~umask)  # the permissions a plain new file gets
        finally:
            os.close(fd)
        write(tmp)
        os.replace(tmp, path)
    except OSError as exc:
        error = FileWriteError(f"{what} {str(path)!r} cannot be written ({exc.strerror or exc})")
        error.errno, error.strerror, error.filename = exc.errno, exc.strerror or str(exc), str(path)
        raise error from None
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)  # (gone once renamed)
    return path


def _save(fig: Figure, path, dpi: int) -> Path:
    FigureCanvasAgg(fig)
    try:
        return write_file(path, lambda p: fig.savefig(p, dpi=dpi))
    finally:
        fig.clf()


def robot_colors(episode: dict) -> list[str]:
    """Each robot's colour in an episode figure: the PAs green, the escorts
    :data:`ESCORT_COLORS` in turn."""
    escorts = np.cumsum([role != "pa" for role in episode["roles"]]) - 1
    return [PA_COLOR if role == "pa" else ESCORT_COLORS[e % len(ESCORT_COLORS)]
            for role, e in zip(episode["roles"], escorts, strict=True)]


def robot_labels(episode: dict) -> list[str]:
    """Each robot's legend label: 'PA' ('PAs' when there are several, all green) or
    'escort i', its motion model, and its speed when no speed changes over the episode."""
    roles = episode["roles"]
    models = [r["model"] for r in episode.get("robots", [])] or [None] * len(roles)
    v = np.asarray(episode["record"].get("speeds") or [], dtype=float)
    fixed = constant_speeds(episode)
    labels, escort = [], 0
    for r, role in enumerate(roles):
        escort += role != "pa"
        name = ("PAs" if roles.count("pa") > 1 else "PA") if role == "pa" else f"escort {escort}"
        extra = [m for m in [models[r]] if m] + ([f"{v[0, r]:g} m/s"] if fixed and v.size else [])
        labels.append(name + (f" ({', '.join(extra)})" if extra else ""))
    return labels


def constant_speeds(episode: dict) -> bool:
    """Whether every robot keeps one speed over the whole episode (the unicycles do): then
    an episode figure gives the speeds in its legend and draws no speed panel."""
    v = np.asarray(episode["record"].get("speeds") or [], dtype=float)
    return not v.size or bool(np.all(np.ptp(v, axis=0) <= 1e-9 * np.maximum(1.0, np.abs(v).max(0))))


def draw_speeds(ax, episode: dict, colors=None, labels=None):
    """Every robot's speed over the episode (PAs green, escorts blue, or ``colors``: one per
    robot), labelled with its motion model (or ``labels``: one per robot; a legend only
    when labels are not given)."""
    rec = episode["record"]
    v = np.asarray(rec["speeds"], dtype=float)
    t = np.asarray(rec["time"], dtype=float)
    models = [r["model"] for r in episode.get("robots", [])] or ["?"] * v.shape[1]
    seen = set()
    for r, role in enumerate(episode["roles"]):
        label = f"{'PA' if role == 'pa' else 'escort'} ({models[r]})" if labels is None else labels[r]
        color = colors[r] if colors is not None else PA_COLOR if role == "pa" else EA_COLOR
        ax.step(t, v[:, r], where="post", color=color, lw=1.4,
                label=None if label in seen else label, zorder=3 if role == "pa" else 2)
        seen.add(label)
    ax.set_xlabel("t [s]", fontsize=8)
    ax.set_ylabel("speed [m/s]", fontsize=8)
    ax.set_ylim(0, max(1.0, 1.15 * float(np.nanmax(v)) if v.size else 1.0))
    ax.grid(alpha=0.3)
    if labels is None:
        ax.legend(fontsize=7, loc="lower right")
    ax.set_title("speeds", fontsize=10)
    ax.tick_params(labelsize=7)
    return ax


def draw_episode(episode: dict, path, *, fractions=(0.25, 0.5, 0.75, 1.0), dpi: int = 150) -> Path:
    """Write a PNG of panels at the given fractions of the episode (1.0 = final state), two
    columns for four panels (about 8 inches wide, so that it reads at a README's width of
    about 900 pixels), and a legend of every robot.

    Every panel has the same view (:func:`episode_view`): the map widened to hold the robots'
    paths, with the map's edge dotted and a marker where a path leaves the view.  Escorts
    have distinct colours (:func:`robot_colors`).  A speed panel below the snapshots shows
    every robot's speed over time when some speed changes (records that keep speeds:
    escortopt 0.2 on); when every speed is constant (unicycles) the legend gives it and
    there is no speed panel.  The title gives method, robot models, escorts, seed, outcome,
    time to goal and min clearance.
    """
    from matplotlib.lines import Line2D

    last = n_frames(episode) - 1
    frames = [round(f * last) for f in fractions]
    speeds = bool(episode["record"].get("speeds")) and not constant_speeds(episode)
    view = episode_view(episode)
    aspect = (view[3] - view[2]) / (view[1] - view[0])
    ncols = int(np.ceil(np.sqrt(len(frames))))
    nrows = int(np.ceil(len(frames) / ncols))
    width = 4.0 * ncols + 0.4
    panel = 4.0 * aspect + 0.35
    speed_h = 1.7 if speeds else 0.0
    fig = Figure(figsize=(width, nrows * panel + speed_h + 1.25), layout="constrained")
    grid = fig.add_gridspec(nrows + speeds, ncols, height_ratios=[panel] * nrows + ([speed_h] if speeds else []))
    colors, labels = robot_colors(episode), robot_labels(episode)
    for i in range(nrows * ncols):
        ax = fig.add_subplot(grid[i // ncols, i % ncols])
        if i >= len(frames):
            ax.set_axis_off()
            continue
        k = frames[i]
        draw_panel(ax, episode, k, extent=view, colors=colors, exits=True,
                   title=f"t = {frame_time(episode, k):g} s" + (" (final)" if k == last else ""))
        ax.tick_params(labelsize=8)
    if speeds:
        draw_speeds(fig.add_subplot(grid[nrows, :]), episode, colors=colors, labels=labels)
    handles = [Line2D([], [], color=c, lw=2, label=lab) for lab, c in dict(zip(labels, colors, strict=True)).items()]
    handles += [Line2D([], [], ls="none", marker="x", color="black", ms=6, mew=1.2, label="true object"),
                Line2D([], [], ls="--", color="darkgreen", lw=1.2, label="goal"),
                Line2D([], [], ls=":", color="0.45", lw=1.0, label="edge of the map")]
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 3), fontsize=8, frameon=False)
    fig.suptitle(_describe(episode), fontsize=9.5)
    return _save(fig, path, dpi)


def draw_snapshot_grid(episodes: dict[str, dict], times: list[float], path, *, dpi: int = 150) -> Path:
    """Write a PNG grid like the paper's Fig. 4: one row per method (key order), one column per time.

    Each panel shows the last frame at or before the column's time; an episode that ended
    before it shows its final state with 'ended' in the title.  Row labels on the left.
    """
    names = list(episodes)
    fig = Figure(figsize=(3.0 * len(times) + 0.6, 3.0 * len(names) + 0.4))
    axes = fig.subplots(len(names), len(times), squeeze=False)
    for i, name in enumerate(names):
        ep = episodes[name]
        for j, t in enumerate(times):
            k, ended = frame_at_time(ep, t)
            label = f"t = {t:g} s" + (f" (ended {frame_time(ep, k):g} s, {ep['outcome']})" if ended else "")
            draw_panel(axes[i, j], ep, k, title=label)
            axes[i, j].title.set_fontsize(8)
        axes[i, 0].set_ylabel(name, fontsize=12, fontweight="bold")
    fig.tight_layout()
    return _save(fig, path, dpi)


def write_gif(episode: dict, path, fps: float = 8, *, size_px: int = 600, grid: int = 150) -> Path:
    """Write an animated GIF with one frame per recorded step plus the final state."""
    from PIL import Image

    dpi = 100
    fig = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    frames = []
    for k in range(n_frames(episode)):
        ax.clear()
        draw_panel(ax, episode, k, grid=grid,
                   title=f"{episode['method']}  t = {frame_time(episode, k):g} s")
        fig.tight_layout()
        canvas.draw()
        rgba = np.asarray(canvas.buffer_rgba())
        frames.append(Image.fromarray(rgba[:, :, :3].copy()).convert("P", palette=Image.Palette.ADAPTIVE))
    fig.clf()
    return write_file(path, lambda p: frames[0].save(p, save_all=True, append_images=frames[1:],
                                                     duration=int(1000 / fps), loop=0), what="animation")
