"""Tests of escortopt.studies.plots: files are written and valid, helpers behave."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from matplotlib.collections import EllipseCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle
from PIL import Image

from escortopt import Config, run_episode
from escortopt.params import Planner, Solvers, Task
from escortopt.solvers import DecCEM
from escortopt.solvers.cem_settings import Cem
from escortopt.studies import plots


@pytest.fixture(scope="module")
def episode() -> dict:
    cfg = Config(method="se", escorts=1, seed=0, task=Task(time_limit=10),
                 planner=Planner(rounds=1, horizon=5), solvers=Solvers(cem=Cem(samples=20, elites=5, iterations=1)))
    # through JSON, as the plots only ever see episode.json
    return json.loads(json.dumps(run_episode(cfg, DecCEM()).to_dict()))


@pytest.fixture
def synthetic() -> dict:
    """Two robots, three recorded steps, two objects, one well-localised."""
    poses = [[[10.0 + 2 * k, 50.0, 0.0], [10.0 + 4 * k, 50.0 + k, np.pi / 2]] for k in range(3)]
    return {
        "method": "se", "escorts": 1, "seed": 0, "outcome": "timeout", "time_to_goal": None,
        "min_clearance": float("inf"), "roles": ["pa", "ea"],
        "parameters": {"scenario": {"map_size": 100.0, "goal": [90.0, 50.0], "n_principals": 1,
                                    "principal_spacing": 5.0},
                       "task": {"goal_radius": 5.0, "collision_radius": 2.0},
                       "dynamics": {"dt": 1.0}},
        "record": {"true_objects": [[30.0, 40.0], [60.0, 60.0]], "time": [0.0, 1.0, 2.0],
                   "poses": poses, "final_poses": [[16.0, 50.0, 0.0], [22.0, 53.0, 1.0]],
                   "belief_mean": [[[31.0, 41.0], [58.0, 62.0]]] * 3,
                   "belief_var": [[25.0, 25.0], [25.0, 0.5], [25.0, 0.01]]},
    }


def many_objects(n: int = 2000, steps: int = 3, seed: int = 0) -> dict:
    """A synthetic episode at scale: ``n`` objects in [200, 800]^2 on a 1,000 m map (the
    paper's density), two robots, ``steps`` recorded steps with speeds, no planning."""
    rng = np.random.default_rng(seed)
    objs = rng.uniform(200.0, 800.0, (n, 2))
    means = [(objs + rng.normal(0, 3.0, objs.shape)).tolist() for _ in range(steps)]
    var = [rng.uniform(0.1, 25.0, n).tolist() for _ in range(steps)]
    poses = [[[10.0 + 2 * k, 500.0, 0.0], [10.0 + 4 * k, 500.0 + k, 0.3]] for k in range(steps)]
    return {
        "method": "se", "escorts": 1, "seed": seed, "outcome": "timeout", "time_to_goal": None,
        "min_clearance": 3.0, "roles": ["pa", "ea"],
        "parameters": {"scenario": {"map_size": 1000.0, "goal": [900.0, 500.0], "n_principals": 1,
                                    "principal_spacing": 5.0},
                       "task": {"goal_radius": 5.0, "collision_radius": 2.0}, "dynamics": {"dt": 1.0}},
        "record": {"true_objects": objs.tolist(), "time": [float(k) for k in range(steps)], "poses": poses,
                   "final_poses": [[10.0 + 2 * steps, 500.0, 0.0], [10.0 + 4 * steps, 500.0 + steps, 0.3]],
                   "speeds": [[2.0, 4.0]] * steps, "belief_mean": means, "belief_var": var},
    }


def direct_heatmap(episode: dict, k: int, n: int = 200, min_std: float | None = None) -> np.ndarray:
    """The belief map as the direct sum of every object's density at every cell (the
    original implementation), the reference of :func:`plots.belief_heatmap`."""
    rec = episode["record"]
    j = min(k, len(rec["belief_mean"]) - 1)
    mean = np.asarray(rec["belief_mean"][j], dtype=float).reshape(-1, 2)
    var = np.asarray(rec["belief_var"][j], dtype=float).reshape(-1)
    xy, _, size = plots._grid(episode, n)
    floor = max(size / n, 0.01 * size) if min_std is None else min_std
    var = np.maximum(var, floor ** 2)
    d2 = ((xy[:, :, None, :] - mean[None, None]) ** 2).sum(-1)
    dens = (np.exp(-d2 / (2 * var)) / (2 * np.pi * var)).sum(-1)
    return dens / dens.max()


def patch_objects(ax, objs, rc, view):
    """The objects as the original draw_panel drew them: one Circle patch each, none culled."""
    for o in objs:
        ax.add_patch(Circle(o, rc, fill=False, ec="black", lw=0.8, zorder=3))
    ax.plot(objs[:, 0], objs[:, 1], "x", color="black", ms=5, mew=1.2, zorder=3)


DEMO = Path(__file__).resolve().parents[1] / "paper_figs" / "demo" / "episode.json"


def test_belief_heatmap_is_the_direct_sum(synthetic):
    """The separable product is the direct sum to rounding: 1e-12 of the maximum at every
    cell (the docstring's claim), on the demo episode, the toy and 500 objects at scale."""
    demo = json.loads(DEMO.read_text())
    cases = [(demo, k, 200, None) for k in (0, 10, plots.n_frames(demo) - 1)]
    cases += [(synthetic, 2, 100, None), (synthetic, 2, 100, 0.05), (many_objects(500, 1), 0, 120, None)]
    for ep, k, n, min_std in cases:
        np.testing.assert_allclose(plots.belief_heatmap(ep, k, n, min_std), direct_heatmap(ep, k, n, min_std),
                                   rtol=0, atol=1e-12)


def _pixels(path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im.convert("RGBA"), dtype=int)


def test_paper_figure_unchanged(tmp_path, monkeypatch):
    """paper_figs/demo at the paper's size (100 m, 20 objects) drawn as before (direct
    heat-map, a patch per circle) and as now: the same image up to the anti-aliasing of the
    circles drawn as one collection.  Tolerance: at most 0.5% of the pixels differ, by at
    most 8 of 255 levels in any channel, 0.01 levels on average (measured: 0.15% of the
    pixels, by at most 2 levels, 0.001 on average; the heat-maps alone are pixel-identical)."""
    demo = json.loads(DEMO.read_text())
    new = _pixels(plots.draw_episode(demo, tmp_path / "new.png"))
    monkeypatch.setattr(plots, "belief_heatmap", direct_heatmap)
    monkeypatch.setattr(plots, "_draw_objects", patch_objects)
    old = _pixels(plots.draw_episode(demo, tmp_path / "old.png"))
    assert new.shape == old.shape
    diff = np.abs(new - old)
    assert (diff.max(-1) > 0).mean() <= 0.005 and diff.max() <= 8 and diff.mean() <= 0.01


def test_objects_are_one_collection_and_one_line():
    ep = many_objects(2000, 2)
    fig = Figure()
    ax = fig.add_subplot(1, 1, 1)
    plots.draw_panel(ax, ep, 1)
    circles = [c for c in ax.collections if isinstance(c, EllipseCollection)]
    assert len(circles) == 1 and circles[0].get_offsets().shape == (2000, 2)
    assert len(ax.patches) == 1 + len(ep["roles"])  # the goal circle and a triangle per robot, no per-object patch
    markers = [ln for ln in ax.lines if ln.get_marker() == "x"]
    assert len(markers) == 1 and len(markers[0].get_xdata()) == 2000


def test_objects_outside_the_view_are_not_drawn(synthetic):
    """Objects (30, 40) and (60, 60), collision radius 2: the margin is 2 m plus 5% of the
    view's larger side."""
    def drawn(extent):
        fig = Figure()
        ax = fig.add_subplot(1, 1, 1)
        plots.draw_panel(ax, synthetic, 3, extent=extent)
        (circles,) = ax.collections
        (marks,) = [ln for ln in ax.lines if ln.get_marker() == "x"]
        assert np.array_equal(circles.get_offsets(), np.column_stack([marks.get_xdata(), marks.get_ydata()]))
        return circles.get_offsets().tolist()

    assert drawn(None) == [[30.0, 40.0], [60.0, 60.0]]
    assert drawn((0, 50, 20, 80)) == [[30.0, 40.0]]  # 60 > 50 + 2 + 0.05 * 60
    assert drawn((0, 57, 0, 100)) == [[30.0, 40.0], [60.0, 60.0]]  # 60 <= 57 + 2 + 0.05 * 100: its circle may show
    assert drawn((50, 0, 80, 20)) == [[30.0, 40.0]]  # limits in either order
    assert drawn((70, 100, 0, 30)) == []


def test_figure_at_scale_renders(tmp_path):
    """2,000 objects on a 1,000 m map, a synthetic record of a few steps (no planning)."""
    out = plots.draw_episode(many_objects(2000, 3), tmp_path / "big.png")
    assert _is_png(out)


def test_belief_heatmap_normalised(synthetic, episode):
    for ep in (synthetic, episode):
        for k in (0, plots.n_frames(ep) - 1):
            h = plots.belief_heatmap(ep, k, n=80)
            assert h.shape == (80, 80)
            assert h.min() >= 0 and h.max() == pytest.approx(1.0)
    # the peak sits at the well-localised object (rows are y)
    h = plots.belief_heatmap(synthetic, 2, n=100)
    iy, ix = np.unravel_index(np.argmax(h), h.shape)
    assert abs(ix + 0.5 - 58.0) <= 1 and abs(iy + 0.5 - 62.0) <= 1


def test_goal_heatmap_peaks_at_goal(synthetic):
    g = plots.goal_heatmap(synthetic, n=100)
    assert g.max() == pytest.approx(1.0, abs=1e-2)
    assert np.unravel_index(np.argmax(g), g.shape) in {(49, 89), (50, 89), (49, 90), (50, 90)}


def test_pose_history_and_frames(synthetic):
    assert plots.n_frames(synthetic) == 4
    assert plots.pose_history(synthetic, 0).shape == (1, 2, 3)
    final = plots.pose_history(synthetic, 3)
    assert final.shape == (4, 2, 3) and final[-1, 1, 0] == 22.0
    with pytest.raises(IndexError):
        plots.pose_history(synthetic, 4)
    assert plots.frame_time(synthetic, 3) == 3.0
    assert plots.frame_at_time(synthetic, 1.5) == (1, False)
    assert plots.frame_at_time(synthetic, 3.0) == (3, False)
    assert plots.frame_at_time(synthetic, 10.0) == (3, True)


def test_triangle_points_along_heading():
    tri = plots._triangle(0.0, 0.0, np.pi / 2, 1.0)
    assert tri[0] == pytest.approx([0.0, 1.0])


def test_draw_panel(synthetic):
    fig = Figure()
    ax = fig.add_subplot(1, 1, 1)
    plots.draw_panel(ax, synthetic, 3, extent=(0, 50, 20, 80))
    assert ax.get_xlim() == (0, 50) and ax.get_ylim() == (20, 80)
    assert ax.get_title() == "t = 3 s"


def _is_png(path) -> bool:
    with Image.open(path) as im:
        return im.format == "PNG" and im.size[0] > 100


def test_draw_episode(tmp_path, episode, synthetic):
    for name, ep in (("real", episode), ("synth", synthetic)):
        out = plots.draw_episode(ep, tmp_path / f"{name}.png")
        assert out.exists() and _is_png(out)


def test_draw_snapshot_grid(tmp_path, episode, synthetic):
    out = plots.draw_snapshot_grid({"se": episode, "toy": synthetic}, [1.0, 5.0, 20.0], tmp_path / "g.png")
    assert _is_png(out)


def test_write_gif(tmp_path, episode):
    out = plots.write_gif(episode, tmp_path / "e.gif", fps=10, size_px=300)
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == plots.n_frames(episode) > 1


def _full_disk(monkeypatch, cls, method):
    """``cls.method(self, path, ...)`` writes the start of the file, then fails as a full disk does."""
    import errno

    def fail(self, path, *args, **kwargs):
        Path(path).write_bytes(b"\x89PNG\r\n")
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(cls, method, fail)


def _estimator_rows() -> list[dict]:
    return [{"log_p_closed": -0.1 * k, "log_p_exact": -0.12 * k} for k in range(1, 6)]


@pytest.mark.parametrize("what", ["episode", "grid", "gif", "study figure"])
def test_a_figure_on_a_full_disk_is_one_line_naming_it_and_keeps_the_previous(tmp_path, monkeypatch, synthetic, what):
    """A figure that cannot be written (a full disk) is a ConfigError naming the file (the
    command line's one line, exit status 2); the previous figure stays whole and no
    temporary file is left."""
    import errno

    from escortopt.params import ConfigError
    from escortopt.studies.figures import draw_estimator_bias

    draw = {"episode": lambda p: plots.draw_episode(synthetic, p),
            "grid": lambda p: plots.draw_snapshot_grid({"se": synthetic}, [1.0], p),
            "gif": lambda p: plots.write_gif(synthetic, p, size_px=200, grid=40),
            "study figure": lambda p: draw_estimator_bias(_estimator_rows(), p)}[what]
    path = tmp_path / ("figure.gif" if what == "gif" else "figure.png")
    draw(path)
    before = path.read_bytes()
    if what == "gif":
        _full_disk(monkeypatch, Image.Image, "save")
    else:
        _full_disk(monkeypatch, Figure, "savefig")
    with pytest.raises(ConfigError, match=r"(figure|animation) .* cannot be written \(No space left on") as info:
        draw(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)
    assert isinstance(info.value, OSError) and info.value.errno == errno.ENOSPC  # (escortopt run names its output)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == [path.name]


@pytest.mark.parametrize("script", ["episode", "solvers"])
def test_a_figure_script_on_a_full_disk_is_one_line(tmp_path, monkeypatch, capsys, synthetic, script):
    """paper_figs/episode.py and paper_figs/solvers.py (the scripts that read no store) on
    a full disk: one line naming the figure, exit status 2."""
    import runpy
    import sys

    episode = tmp_path / "episode.json"
    episode.write_text(json.dumps(synthetic))
    figure = tmp_path / ("episode.png" if script == "episode" else "solvers.png")
    argv = [str(episode)] if script == "episode" else ["--out", str(figure)]
    _full_disk(monkeypatch, Figure, "savefig")
    monkeypatch.setattr(sys, "argv", [f"{script}.py", *argv])
    with pytest.raises(SystemExit) as info:
        runpy.run_path(str(Path(__file__).parents[1] / "paper_figs" / f"{script}.py"), run_name="__main__")
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and str(figure) in err, err
    assert [p.name for p in tmp_path.iterdir()] == ["episode.json"]


def test_episode_view_holds_the_paths_and_marks_where_one_leaves(synthetic):
    """The view widens to the paths (plus 4% of the map) up to 25% of the map beyond its
    edge; a path going farther gets an outward marker on the edge, labelled with how far."""
    ep = json.loads(json.dumps(synthetic))
    assert plots.episode_view(ep) == (0.0, 100.0, 0.0, 100.0)  # every path inside the map
    ep["record"]["final_poses"] = [[16.0, 50.0, 0.0], [112.0, 53.0, 0.0]]
    assert plots.episode_view(ep) == (0.0, 116.0, 0.0, 100.0)
    ep["record"]["final_poses"] = [[16.0, 50.0, 0.0], [180.0, 53.0, 0.0]]
    view = plots.episode_view(ep)
    assert view == (0.0, 125.0, 0.0, 100.0)
    fig = Figure()
    ax = fig.add_subplot(1, 1, 1)
    plots.draw_panel(ax, ep, 3, extent=view, colors=plots.robot_colors(ep), exits=True)
    (exit_,) = [ln for ln in ax.lines if ln.get_marker() == ">"]
    assert exit_.get_xdata() == pytest.approx(125.0) and exit_.get_color() == plots.ESCORT_COLORS[0]
    assert [t.get_text() for t in ax.texts] == ["x = 180 m"]


def test_episode_figure_colours_legend_and_speed_panel(tmp_path, monkeypatch, synthetic):
    """Escorts in distinct colours with a legend; constant speeds go into the legend and
    the figure has no speed panel, varying speeds get one."""
    ep = json.loads(json.dumps(synthetic))
    ep["roles"] = ["pa", "ea", "ea"]
    ep["robots"] = [{"model": "unicycle"}] * 3
    ep["record"]["poses"] = [[*p, p[1]] for p in ep["record"]["poses"]]
    ep["record"]["final_poses"] = ep["record"]["final_poses"] + [ep["record"]["final_poses"][1]]
    ep["record"]["speeds"] = [[2.0, 4.0, 4.0]] * 3
    colors = plots.robot_colors(ep)
    assert colors[0] == plots.PA_COLOR and len(set(colors)) == 3
    assert plots.robot_labels(ep) == ["PA (unicycle, 2 m/s)", "escort 1 (unicycle, 4 m/s)",
                                      "escort 2 (unicycle, 4 m/s)"]
    drawn = []
    monkeypatch.setattr(plots, "_save", lambda fig, path, dpi: drawn.append(
        (len(fig.axes), [t.get_text() for t in fig.legends[0].texts])))
    plots.draw_episode(ep, tmp_path / "a.png")
    ep["record"]["speeds"] = [[2.0, 4.0, 4.0], [1.5, 4.0, 3.0], [2.0, 4.0, 4.0]]
    plots.draw_episode(ep, tmp_path / "b.png")
    assert drawn[0][0] == 4 and drawn[1][0] == 5  # four snapshots, then a speed panel
    assert drawn[0][1][:3] == ["PA (unicycle, 2 m/s)", "escort 1 (unicycle, 4 m/s)", "escort 2 (unicycle, 4 m/s)"]
    assert drawn[1][1][:3] == ["PA (unicycle)", "escort 1 (unicycle)", "escort 2 (unicycle)"]
