"""Exported models round-trip: a deserialised function, and the generated C code compiled
and loaded back, give the same numbers as the original."""

import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from escortopt.export import FORMAT_VERSION, model_functions
from escortopt.studies.cli import main

T, N, B = 5, 3, 2


def _random_args(f, rng):
    return [rng.uniform(0.5, 3.0, f.size_in(i)) for i in range(f.n_in())]


def test_export_command_writes_every_function(tmp_path, capsys):
    """The .casadi files and the manifest by default; the C code only with --c."""
    assert main(["export", "--out", str(tmp_path), "--horizon", str(T), "--objects", str(N),
                 "--escorts", str(B)]) == 0
    names = set(model_functions(T, N, B))
    assert {p.stem for p in tmp_path.glob("*.casadi")} == names
    assert {p.name for p in tmp_path.iterdir()} == {f"{n}.casadi" for n in names} | {"manifest.json"}
    assert main(["export", "--out", str(tmp_path), "--horizon", str(T), "--objects", str(N),
                 "--escorts", str(B), "--c"]) == 0
    assert (tmp_path / "escortopt_models.c").exists() and (tmp_path / "escortopt_models.h").exists()
    rng = np.random.default_rng(0)
    for name, f in model_functions(T, N, B).items():
        g = ca.Function.load(str(tmp_path / f"{name}.casadi"))
        assert g.name_in() == f.name_in() and g.name_out() == f.name_out()
        args = _random_args(f, rng)
        for a, b in zip(f.call(args), g.call(args), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs a C compiler")
def test_generated_c_code_compiles_and_gives_the_same_numbers(tmp_path):
    assert main(["export", "--out", str(tmp_path), "--horizon", str(T), "--objects", str(N),
                 "--escorts", str(B), "--c"]) == 0
    lib = tmp_path / "libescortopt_models.so"
    subprocess.run(["gcc", "-O1", "-fPIC", "-shared", str(tmp_path / "escortopt_models.c"), "-o", str(lib), "-lm"],
                   check=True)
    rng = np.random.default_rng(1)
    for name in ("pa_reward", "se_reward", "mi_ucb_reward_hard", "rollout", "bicycle_step", "bicycle_rollout",
                 "bicycle_pa_reward", "bicycle_rollout_unclipped", "track", "pa_reward_moving", "se_reward_moving",
                 "mi_ucb_reward_moving_hard", "smoothed_variance"):
        f = model_functions(T, N, B)[name]
        g = ca.external(name, str(lib))
        args = _random_args(f, rng)
        for a, b in zip(f.call(args), g.call(args), strict=True):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-12)
    manifest, _ = _load_export(tmp_path)
    for name in ("bicycle_step", "pa_reward", "bicycle_ode"):  # the C code carries the defaults too
        g = ca.external(name, str(lib))
        assert [g.default_in(k) for k in range(g.n_in())] == \
            [io["default_in"] for io in manifest["functions"][name]["inputs"]], name


def test_exported_bicycle_functions_are_the_model_the_simulator_steps():
    """bicycle_step / bicycle_rollout / bicycle_pa_reward against escortopt.robots.Bicycle,
    positionally in the documented order, where the speed stays inside its bounds (where
    the solvers' unclipped twin is the same motion; the clips: the round-trip tests)."""
    from escortopt.robots import Bicycle
    from escortopt.satisfaction import log_avoid_closed, log_reach

    fns = model_functions(T, N, B)
    bike = ["l_f", "l_r", "delta_max", "a_min", "a_max", "v_max"]
    assert fns["bicycle_step"].name_in() == ["state", "control", "dt", *bike]
    assert fns["bicycle_pa_reward"].name_in() == ["x0", "U", "mean", "variance", "goal", "dt", *bike, "P_O",
                                                   "r_O", "r_D"]
    p = (0.7, 0.9, 0.46, -3.0, 2.0, 10.0)
    model = Bicycle(0.7, 0.9, 0.46, -3.0, 2.0, 10.0, 2.0)
    rng = np.random.default_rng(2)
    x0 = np.array([10.0, 50.0, 0.3, 2.0])
    U = np.stack([rng.uniform(-0.3, 0.3, T), rng.uniform(-0.4, 0.4, T)], axis=1)
    X = model.rollout(x0, U[None], 1.0)[0]
    assert np.all((X[:, 3] > 0) & (X[:, 3] < 10.0))
    np.testing.assert_allclose(np.asarray(fns["bicycle_rollout"](x0, U, 1.0, *p)).T, X, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(fns["bicycle_step"](x0, U[0], 1.0, *p)).ravel(), X[1], atol=1e-12)
    # the solvers' twin (Bicycle.sym_rollout, unclipped), exported as bicycle_rollout_unclipped, is the same
    # motion here
    sym = model.sym_rollout(ca.DM(x0), ca.DM(U), 1.0, ca.DM(model.param_values()))
    np.testing.assert_allclose(np.asarray(ca.evalf(sym)).T, X, rtol=0, atol=1e-12)
    assert fns["bicycle_rollout_unclipped"].name_in() == ["x0", "U", "dt", "l_f", "l_r"]
    np.testing.assert_allclose(np.asarray(fns["bicycle_rollout_unclipped"](x0, U, 1.0, 0.7, 0.9)).T, X, rtol=0,
                               atol=1e-12)
    mean, var, goal = rng.uniform(10, 20, (N, 2)), rng.uniform(1, 5, N), np.array([90.0, 50.0])
    P = X[None, 1:, :2]
    expected = log_avoid_closed(P, mean, var, 0.95, 3.0)[0] + log_reach(P, goal, 25.0)[0]
    got = float(fns["bicycle_pa_reward"](x0, U, mean.T, var, goal, 1.0, *p, 0.95, 3.0, 25.0))
    assert got == pytest.approx(expected, rel=1e-12)
    got = float(fns["bicycle_pa_reward_unclipped"](x0, U, mean.T, var, goal, 1.0, 0.7, 0.9, 0.95, 3.0, 25.0))
    assert got == pytest.approx(expected, rel=1e-12)


def test_the_unclipped_bicycle_is_the_twin_the_solvers_plan_on():
    """bicycle_rollout_unclipped is Bicycle.sym_rollout (what solvers/symbolic_reward.py
    builds the gradient solvers' problems from) for any controls, inside the bounds or not."""
    from escortopt.robots import Bicycle

    model = Bicycle(0.7, 0.9, 0.46, -3.0, 2.0, 3.0, 1.0)
    f = model_functions(T, N, B)["bicycle_rollout_unclipped"]
    for x0, plan in CLIP_PLANS:
        U = np.array(plan, dtype=float)[:T]
        sym = np.asarray(ca.evalf(model.sym_rollout(ca.DM(x0), ca.DM(U), 0.8, ca.DM(model.param_values()))))
        np.testing.assert_array_equal(np.asarray(f(x0, U, 0.8, 0.7, 0.9)), sym)


def test_export_rejects_bad_sizes(capsys, tmp_path):
    assert main(["export", "--horizon", "0"]) == 2
    assert "--horizon must be an integer in [1, 1000]" in capsys.readouterr().err
    blind = tmp_path / "blind.toml"
    blind.write_text('method = "blind"\n')
    assert main(["export", "--out", str(tmp_path / "out"), "--config", str(blind)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --escorts must be an integer >= 1") and "escorts is 0" in err
    assert not (tmp_path / "out").exists()  # before any work
    bad = tmp_path / "bad.toml"
    bad.write_text("[robots.pa]\nv_max = -1.0\n")
    assert main(["export", "--out", str(tmp_path / "out"), "--config", str(bad)]) == 2
    assert "robots.pa.v_max must be" in capsys.readouterr().err
    assert main(["export", "--config", str(tmp_path / "missing.toml"), "--describe"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_describe_lists_every_exported_function_with_its_shapes(capsys):
    assert main(["export", "--describe"]) == 0
    out = capsys.readouterr().out
    for name in model_functions(T, N, B):
        assert f"`{name}" in out
    for row in ("`U` | (T, 2) | columns a m/s^2, delta rad", "`mean` | (2, N) | m", "`U_E` | (T, B) | rad/s",
                "`X` | (4, T+1) | rows x m, y m, psi rad, v m/s", "`v_max` | scalar | m/s"):
        assert row in out, row


# ------------------------------------------------------------------ the manifest and the bicycle


def _bicycle_config(tmp_path, **pa):
    """A config file whose PA is a bicycle with the given fields (the rest the defaults)."""
    robot = dict(model="bicycle", l_f=0.7, l_r=0.9, delta_max=0.46, a_min=-3.0, a_max=2.0, v_max=3.0, v_start=1.0)
    robot.update(pa)
    path = tmp_path / "bike.toml"
    path.write_text("[planner]\nhorizon = 6\n[scenario]\nn_objects = 3\n[robots.pa]\n"
                    + "".join(f"{k} = {v!r}\n".replace("'", '"') for k, v in robot.items()))
    return path


def _load_export(out):
    import json

    manifest = json.loads((out / "manifest.json").read_text())
    return manifest, {name: ca.Function.load(str(out / entry["file"])) for name, entry in manifest["functions"].items()}


def _defaults(entry):
    """The manifest's default of every input that has one, by input name."""
    return {i["name"]: i["default"] for i in entry["inputs"] if "default" in i}


# controls (T = 6 steps of (a, delta)) that saturate the speed at v_max inside a step, stop
# it at 0 inside a step, start it above v_max, and lie outside the control bounds
CLIP_PLANS = [
    (np.array([0.0, 0.0, 0.3, 1.0]), [(2.0, 0.3), (2.0, -0.2), (1.5, 0.46), (-3.0, 0.1), (-3.0, -0.3), (0.5, 0.0)]),
    (np.array([5.0, 1.0, -0.4, 2.9]), [(1.0, 0.2), (9.0, 2.0), (-9.0, -2.0), (0.0, 0.0), (2.0, 0.45), (-0.5, 0.1)]),
    (np.array([1.0, 1.0, 2.0, 7.0]), [(0.0, 0.1), (-2.0, 0.0), (-3.0, 0.46), (-1.0, -0.46), (2.0, 0.0), (2.0, 0.2)]),
    (np.array([1.0, 1.0, 2.0, -1.0]), [(0.0, 0.1), (1.0, 0.0), (-3.0, 0.2), (2.0, -0.46), (2.0, 0.0), (0.3, 0.2)]),
]


def test_exported_bicycle_is_the_library_bicycle_with_its_speed_clipping_after_a_round_trip(tmp_path):
    """The files' bicycle_step and bicycle_rollout, called with the manifest's defaults,
    step exactly as escortopt.robots.Bicycle (the speed clipped piecewise to [0, v_max]
    inside a step, the controls clipped to their bounds)."""
    from escortopt.params import load_config
    from escortopt.robots import robot_model

    cfg = load_config(_bicycle_config(tmp_path))
    assert main(["export", "--out", str(tmp_path / "out"), "--config", str(tmp_path / "bike.toml"), "--no-c"]) == 0
    manifest, fns = _load_export(tmp_path / "out")
    model = robot_model(cfg.robots.pa)
    step, rollout = fns["bicycle_step"], fns["bicycle_rollout"]
    kw_step, kw_roll = _defaults(manifest["functions"]["bicycle_step"]), \
        _defaults(manifest["functions"]["bicycle_rollout"])
    assert kw_step["v_max"] == 3.0 and kw_step["l_f"] == 0.7 and kw_step["dt"] == 1.0
    assert manifest["sizes"] == {"T": 6, "N": 3, "B": 2}  # the config's horizon, objects and escorts
    assert manifest["parameters"]["robots.pa.v_max"] == 3.0 and manifest["config"]["robots"]["pa"]["l_r"] == 0.9
    assert kw_roll["x0"] == [10.0, 50.0, 0.0, 1.0]  # the start state, at robots.pa.v_start
    saturated = stopped = 0
    for x0, plan in CLIP_PLANS:
        U = np.array(plan, dtype=float)
        X = model.rollout(x0, U[None], cfg.dynamics.dt)[0]
        saturated += int(np.sum(X[1:, 3] == model.v_max))
        stopped += int(np.sum(X[1:, 3] == 0.0))
        got = np.asarray(rollout(x0=x0, U=U, **{k: v for k, v in kw_roll.items() if k not in ("x0",)})["X"])
        np.testing.assert_allclose(got.T, X, rtol=0, atol=1e-9)
        for t in range(len(U)):
            nxt = np.asarray(step(state=X[t] if t else x0, control=U[t], **{k: v for k, v in kw_step.items()
                                                                           if k != "state"})["next_state"]).ravel()
            np.testing.assert_allclose(nxt, model.step(X[t] if t else x0, U[t], cfg.dynamics.dt), rtol=0, atol=1e-9)
    assert saturated >= 3 and stopped >= 3  # the plans exercise both clips


def test_exported_bicycle_pa_reward_rolls_out_the_clipped_bicycle(tmp_path):
    from escortopt.params import load_config
    from escortopt.robots import robot_model
    from escortopt.satisfaction import log_avoid_closed, log_reach

    cfg = load_config(_bicycle_config(tmp_path))
    assert main(["export", "--out", str(tmp_path / "out"), "--config", str(tmp_path / "bike.toml"), "--no-c"]) == 0
    manifest, fns = _load_export(tmp_path / "out")
    kw = _defaults(manifest["functions"]["bicycle_pa_reward"])
    model = robot_model(cfg.robots.pa)
    rng = np.random.default_rng(3)
    mean, var = rng.uniform(10, 20, (3, 2)), rng.uniform(1, 5, 3)
    for x0, plan in CLIP_PLANS:
        U = np.array(plan, dtype=float)
        P = model.rollout(x0, U[None], cfg.dynamics.dt)[:, 1:, :2]
        expected = log_avoid_closed(P, mean, var, cfg.task.p_obstacle, cfg.task.object_radius)[0] + \
            log_reach(P, np.array(cfg.scenario.goal), cfg.task.reach_scale)[0]
        args = {**kw, "x0": x0, "U": U, "mean": mean.T, "variance": var}
        assert float(fns["bicycle_pa_reward"](**args)["reward"]) == pytest.approx(expected, rel=1e-9)


def test_manifest_describes_every_exported_function_as_loaded(tmp_path):
    """Every file is in the manifest; each input's name and shape are the loaded
    function's, each has units; the sizes and the config are the ones exported with."""
    import json

    from escortopt.params import Config

    assert main(["export", "--out", str(tmp_path), "--horizon", str(T), "--objects", str(N),
                 "--escorts", str(B), "--no-c"]) == 0
    manifest, fns = _load_export(tmp_path)
    assert set(fns) == {p.stem for p in tmp_path.glob("*.casadi")} == set(model_functions(T, N, B))
    assert manifest["sizes"] == {"T": T, "N": N, "B": B}
    cfg = Config()
    assert manifest["config"] == json.loads(json.dumps(cfg.to_dict()))
    assert manifest["dt"] == cfg.dynamics.dt and manifest["robots"] == manifest["config"]["robots"]
    assert manifest["robots"]["pa"]["v_max"] == cfg.robots.pa.v_max and manifest["robots"]["ea"]["speed"] == 4.0
    for field, value in manifest["parameters"].items():
        want = cfg
        for key in field.split("."):
            want = getattr(want, key)
        assert value == json.loads(json.dumps(want)), field
    for name, g in fns.items():
        entry = manifest["functions"][name]
        assert [i["name"] for i in entry["inputs"]] == g.name_in(), name
        assert len(entry["inputs"]) == g.n_in()
        assert [tuple(i["shape"]) for i in entry["inputs"]] == [g.size_in(k) for k in range(g.n_in())], name
        assert [o["name"] for o in entry["outputs"]] == g.name_out(), name
        assert [tuple(o["shape"]) for o in entry["outputs"]] == [g.size_out(k) for k in range(g.n_out())], name
        for io in entry["inputs"] + entry["outputs"]:
            assert io["units"], (name, io["name"])
            assert io["description"], (name, io["name"])
    # every default is the config's value of the field the input names
    data = cfg.to_dict()
    checked = 0
    for entry in manifest["functions"].values():
        for i in entry["inputs"]:
            if "default" not in i:
                continue
            values = []
            for path in i["config"].split(", "):  # a start state names several fields
                value = data
                for key in path.split("."):
                    value = value[key]
                values += list(value) if isinstance(value, (list, tuple)) else [value]
            if i["name"] == "info":
                assert i["default"] == pytest.approx(1.0 / values[0])
            elif i["name"] == "x0_E":
                assert i["default"] == [[v] * B for v in values]
            else:
                assert i["default"] == (values if len(values) > 1 else values[0]), (entry["file"], i["name"])
            checked += 1
    assert checked > 40
    step = manifest["functions"]["bicycle_step"]
    names = {i["name"]: i for i in step["inputs"]}
    assert names["v_max"]["config"] == "robots.pa.v_max" and names["v_max"]["default"] == 2.0
    assert names["dt"]["config"] == "dynamics.dt"
    pa_reward = {i["name"]: i for i in manifest["functions"]["pa_reward"]["inputs"]}
    assert pa_reward["P_O"]["config"] == "task.p_obstacle" and pa_reward["r_O"]["config"] == "task.object_radius"
    assert pa_reward["r_D"]["config"] == "task.reach_scale" and pa_reward["speed"]["default"] == 2.0
    escort = {i["name"]: i for i in manifest["functions"]["se_reward"]["inputs"]}
    assert escort["speed"]["config"] == "robots.ea.speed" and escort["speed"]["default"] == 4.0
    assert pa_reward["x0"]["default"] == [10.0, 50.0, 0.0]
    assert names["state"]["default"] == [10.0, 50.0, 0.0, 2.0]


def test_manifest_units_tell_the_models_apart():
    """The unicycle's 3-state and the bicycle's 4-state are described each as itself, and
    the bicycle rollout's rows include the speed in m/s."""
    from escortopt.export import manifest

    fns = manifest(T=T, N=N, B=B)["functions"]
    uni = {i["name"]: i for i in fns["unicycle_step"]["inputs"]}["state"]
    bike = {i["name"]: i for i in fns["bicycle_step"]["inputs"]}["state"]
    assert uni["components"]["names"] == ["x", "y", "theta"] and uni["components"]["units"] == ["m", "m", "rad"]
    assert bike["components"]["names"] == ["x", "y", "psi", "v"]
    assert bike["components"]["units"] == ["m", "m", "rad", "m/s"]
    X = fns["bicycle_rollout"]["outputs"][0]
    assert X["components"]["units"] == ["m", "m", "rad", "m/s"] and "m/s" in X["units"]
    assert fns["bicycle_rollout"]["sizes"] == ["T"] and fns["se_reward"]["sizes"] == ["T", "N", "B"]
    U = {i["name"]: i for i in fns["bicycle_rollout"]["inputs"]}["U"]
    assert U["components"]["axis"] == 1 and U["components"]["units"] == ["m/s^2", "rad"]
    assert U["bounds"]["lower"] == [-3.0, -0.46] and U["bounds"]["upper"] == [2.0, 0.46]


def test_the_docs_table_is_generated_from_the_manifest():
    """docs/symbolic-api.md and docs/export-interface.md (the smooth models) hold exactly
    what `escortopt export --describe` prints (the manifest of the default config as a
    table), and name every input of every function."""
    from pathlib import Path

    from escortopt.export import BEGIN, END, MOVING_FUNCTIONS, SMOOTH_MODELS, describe, manifest

    docs = Path(__file__).resolve().parents[1] / "docs"
    for page, kw in (("symbolic-api.md", {"exclude": SMOOTH_MODELS + MOVING_FUNCTIONS}),
                     ("export-interface.md", {"names": SMOOTH_MODELS}),
                     ("export-moving.md", {"names": MOVING_FUNCTIONS})):
        text = (docs / page).read_text()
        assert BEGIN in text and END in text, page
        assert text.split(BEGIN, 1)[1].split(END, 1)[0].strip("\n") == describe(**kw).strip("\n"), page
    table = describe()
    for name, entry in manifest(T=T, N=N, B=B)["functions"].items():
        assert f"`{name}" in table
        for i in entry["inputs"]:
            assert f"`{i['name']}`" in table
            if "config" in i:
                assert f"`{i['config']}`" in table


def test_the_exported_moving_functions_are_the_numpy_reference(tmp_path):
    """track, pa_reward_moving and se_reward_moving_hard as loaded from the files, with the
    manifest's defaults, give escortopt.motion's track and rewards on a motion-aware belief."""
    from escortopt import dynamics, motion
    from escortopt.params import Config
    from escortopt.rewards import EscortModel, MovingEscortScorer

    assert main(["export", "--out", str(tmp_path), "--horizon", str(T), "--objects", str(N), "--escorts", "1",
                 "--no-c"]) == 0
    manifest, fns = _load_export(tmp_path)
    entries = manifest["functions"]
    pa = {i["name"]: i for i in entries["pa_reward_moving"]["inputs"]}
    assert pa["mean_t"]["shape"] == [2, N * T] and pa["mean_t"]["shape_text"] == "(2, N*T)"
    assert pa["var_t"]["shape"] == [N, T]
    se = {i["name"]: i for i in entries["se_reward_moving"]["inputs"]}
    assert se["q"]["config"] == "objects.q" and se["C"]["shape"] == [3, N]
    cfg = Config()
    defaults = {name: {i["name"]: np.array(i["default"]) for i in e["inputs"] if "default" in i}
                for name, e in entries.items()}
    rng = np.random.default_rng(3)
    mean = np.stack([rng.uniform(15, 35, N), rng.uniform(44, 56, N)], -1)  # near the escort's path
    velocity = rng.uniform(-1, 1, (N, 2))
    C = np.stack([rng.uniform(1, 20, N), rng.uniform(-0.2, 0.2, N), rng.uniform(0.1, 0.3, N)], -1)
    tr = motion.track(mean, velocity, C, T, cfg.dynamics.dt, cfg.objects.q)
    out = fns["track"](**{**defaults["track"], "mean": mean.T, "velocity": velocity.T, "C": C.T})
    np.testing.assert_allclose(np.asarray(out["mean_t"]), tr.mean.reshape(T * N, 2).T, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(out["var_t"]), tr.var.T, rtol=1e-12)
    U = rng.uniform(-0.5, 0.5, T)
    task = cfg.task
    got = float(fns["pa_reward_moving"](**{**defaults["pa_reward_moving"], "U": U, "mean_t": out["mean_t"],
                                           "var_t": out["var_t"]})["reward"])
    X = dynamics.rollout(np.array([10.0, 50.0, 0.0]), U[None], cfg.robots.pa.speed, cfg.dynamics.dt,
                         cfg.robots.pa.u_max)[0, 1:, :2]
    ref = float(motion.pa_reward_moving(X[None], tr, cfg.scenario.goal, task.p_obstacle, task.object_radius,
                                        task.reach_scale)[0])
    assert got == pytest.approx(ref, rel=1e-10)
    U_E = rng.uniform(-0.5, 0.5, (T, 1))
    got = float(fns["se_reward_moving_hard"](**{**defaults["se_reward_moving_hard"], "X_A": X.T, "U_E": U_E,
                                                "mean_t": out["mean_t"], "var_t": out["var_t"],
                                                "C": C.T})["reward"])
    P = dynamics.rollout(np.array([10.0, 50.0, 0.0]), U_E.T, cfg.robots.ea.speed, cfg.dynamics.dt,
                         cfg.robots.ea.u_max)[0, 1:, :2]
    scorer = MovingEscortScorer("se", tr, X[None, None], np.zeros((1, T, N)), EscortModel.from_config(cfg), "numpy")
    ref = float(scorer(P[None])[0])
    assert got == pytest.approx(ref, rel=1e-9, abs=1e-12)
    assert abs(ref) > 1e-4  # the escort looks: not vacuous


# ------------------------------------------------------------------ writing the export


SMALL = ["--horizon", "3", "--objects", "2", "--escorts", "1", "--no-c"]


def _files(out):
    """Every entry of ``out`` (hidden ones too) with its bytes."""
    return {p.name: p.read_bytes() if p.is_file() else None for p in out.iterdir()}


def _fail_at_save(monkeypatch, n, exc):
    """Make the ``n``-th ``casadi.Function.save`` (from 1) raise ``exc``, the ones before write."""
    calls = {"n": 0}
    real = ca.Function.save

    def save(self, path, *args):
        calls["n"] += 1
        if calls["n"] == n:
            raise exc
        return real(self, path, *args)

    monkeypatch.setattr(ca.Function, "save", save)


@pytest.mark.parametrize("where", ["save", "empty", "manifest"])
def test_export_on_a_full_disk_is_one_line_and_keeps_the_previous_export(tmp_path, capsys, monkeypatch, where):
    """A full disk while the export is written (a save that raises ENOSPC; CasADi's own
    writer, which says nothing and leaves the file empty; the manifest's write) is one
    line naming the directory with exit status 2, and the previous export stays whole."""
    import errno
    from pathlib import Path

    out = tmp_path / "export"
    (tmp_path / "export").mkdir()
    (out / "mine.txt").write_text("the user's own file")
    assert main(["export", "--out", str(out), *SMALL]) == 0
    before = _files(out)
    capsys.readouterr()
    full = OSError(errno.ENOSPC, "No space left on device")
    if where == "save":
        _fail_at_save(monkeypatch, 5, full)
    elif where == "empty":
        real = ca.Function.save
        monkeypatch.setattr(ca.Function, "save", lambda self, path, *a: (real(self, path, *a),
                                                                         open(path, "w").close()))
    else:
        real_write = Path.write_text

        def write_text(self, *args, **kwargs):
            if self.name == "manifest.json":
                raise full
            return real_write(self, *args, **kwargs)

        monkeypatch.setattr(Path, "write_text", write_text)
    assert main(["export", "--out", str(out), "--horizon", "2", "--objects", "2", "--escorts", "1", "--no-c"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and str(out) in err, err
    assert "Traceback" not in err
    assert _files(out) == before


def test_an_interrupted_export_keeps_the_previous_export(tmp_path, capsys, monkeypatch):
    """An export interrupted while it writes (Ctrl-C in a save) leaves the previous
    export whole and no temporary directory."""
    out = tmp_path / "export"
    assert main(["export", "--out", str(out), *SMALL]) == 0
    before = _files(out)
    _fail_at_save(monkeypatch, 7, KeyboardInterrupt())
    assert main(["export", "--out", str(out), "--horizon", "2", "--objects", "2", "--escorts", "1", "--no-c"]) == 130
    assert _files(out) == before


def test_an_export_terminated_by_sigterm_keeps_the_previous_export(tmp_path):
    """SIGTERM in the middle of an export (in a process of its own): the previous export
    whole and no temporary directory left."""
    import os
    import sys

    out = tmp_path / "export"
    assert main(["export", "--out", str(out), *SMALL]) == 0
    before = _files(out)
    script = (
        "import os, signal, sys\n"
        "import casadi as ca\n"
        "from escortopt.studies.cli import main\n"
        "real, n = ca.Function.save, [0]\n"
        "def save(self, path, *a):\n"
        "    n[0] += 1\n"
        "    real(self, path, *a)\n"
        "    if n[0] == 6:\n"
        "        os.kill(os.getpid(), signal.SIGTERM)\n"
        "ca.Function.save = save\n"
        "sys.exit(main(sys.argv[1:]))\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.run([sys.executable, "-c", script, "export", "--out", str(out), "--horizon", "2",
                           "--objects", "2", "--escorts", "1", "--no-c"], env=env, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 143, proc.stderr
    assert _files(out) == before


def test_an_export_replaces_only_its_own_files(tmp_path):
    """An export over an earlier one: the earlier export's files it does not write (the C
    code, without --c) are removed, the user's other files in the directory kept."""
    out = tmp_path / "export"
    out.mkdir()
    (out / "controller.c").write_text("int main(void) { return 0; }\n")
    assert main(["export", "--out", str(out), "--horizon", "2", "--objects", "2", "--escorts", "1", "--c"]) == 0
    assert (out / "escortopt_models.c").exists() and (out / "escortopt_models.h").exists()
    assert main(["export", "--out", str(out), *SMALL]) == 0
    names = {p.name for p in out.iterdir()}
    assert names == {"controller.c", "manifest.json"} | {f"{n}.casadi" for n in model_functions(3, 2, 1)}
    assert (out / "controller.c").read_text() == "int main(void) { return 0; }\n"


def test_export_horizon_has_planner_horizons_range(capsys, monkeypatch, tmp_path):
    """--horizon is refused outside planner.horizon's range, before any work."""
    import escortopt.export
    from escortopt.params import ConfigError, Planner

    def no_export(*args, **kwargs):
        raise AssertionError("exported")

    monkeypatch.setattr(escortopt.export, "export_models", no_export)
    hi = escortopt.export.MAX_HORIZON
    Planner(horizon=hi)
    with pytest.raises(ConfigError, match=r"planner.horizon must be an integer in \[1, "):
        Planner(horizon=hi + 1)
    for bad in (0, hi + 1):
        assert main(["export", "--out", str(tmp_path / "out"), "--horizon", str(bad)]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"error: --horizon must be an integer in [1, {hi}]") and err.count("\n") == 1, err
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ defaults, smooth models, the interface


def test_a_call_that_omits_inputs_takes_the_configs_values(tmp_path):
    """An exported function (as loaded, and as compiled C code carries them) fills an input
    left out of a call by name with the config's value: bicycle_step without its bounds
    steps as with them (not with zero bounds), for the config exported with."""
    cfg_path = _bicycle_config(tmp_path, v_max=3.5, a_max=1.5)
    assert main(["export", "--out", str(tmp_path / "out"), "--config", str(cfg_path), "--horizon", "2",
                 "--objects", "2", "--escorts", "1", "--no-c"]) == 0
    manifest, fns = _load_export(tmp_path / "out")
    assert manifest["format_version"] == FORMAT_VERSION
    step = fns["bicycle_step"]
    kw = dict(state=[0.0, 0.0, 0.0, 1.0], control=[1.0, 0.3], dt=1.0, l_f=0.8, l_r=0.8)
    full = np.asarray(step(**kw, delta_max=0.46, a_min=-3.0, a_max=1.5, v_max=3.5)["next_state"]).ravel()
    short = np.asarray(step(**kw)["next_state"]).ravel()
    np.testing.assert_array_equal(short, full)
    assert full[3] == 2.0 and full[0] > 1.0
    for name, entry in manifest["functions"].items():
        g = fns[name]
        for k, io in enumerate(entry["inputs"]):
            assert g.default_in(k) == io["default_in"], (name, io["name"])
            d = io.get("default")
            if isinstance(d, float):
                assert io["default_in"] == d, (name, io["name"])
    pa = {io["name"]: io for io in manifest["functions"]["pa_reward"]["inputs"]}
    assert pa["dt"]["default_in"] == 1.0 and pa["variance"]["default_in"] == 25.0 and pa["x0"]["default_in"] == 0


def test_smooth_models_are_the_clipped_steps_inside_the_bounds_and_solve_their_odes():
    """bicycle_step_unclipped and unicycle_step_unclipped equal the clipped steps (the
    library's robots) where the controls and the speed keep their bounds, to 1e-12; the
    ODEs integrated by RK4 (200 sub-steps over dt) give the steps to 1e-12 (the steps are
    exact for held controls: the difference is RK4's error); the bounds are the
    manifest's constraints."""
    from escortopt.export import manifest
    from escortopt.robots import Bicycle, Unicycle

    fns = model_functions(2, 2, 1)
    bike, uni = Bicycle(0.7, 0.9, 0.46, -3.0, 2.0, 3.0, 1.0), Unicycle(2.0, 0.6)
    rng = np.random.default_rng(5)

    def rk4(f, x, dt, n=200):
        """x (nx, K) integrated over dt (K,) in n RK4 sub-steps of xdot = f(x)."""
        h = dt / n
        for _ in range(n):
            k1 = f(x)
            k2 = f(x + h / 2 * k1)
            k3 = f(x + h / 2 * k2)
            k4 = f(x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    K = 20
    dt = rng.uniform(0.2, 1.0, K)
    x = np.stack([rng.uniform(0, 50, K), rng.uniform(0, 50, K), rng.uniform(-3, 3, K), rng.uniform(0.5, 2.5, K)])
    u = np.stack([rng.uniform(-0.5, 0.5, K), rng.uniform(-0.46, 0.46, K)])
    w = rng.uniform(-0.6, 0.6, K)
    got = np.asarray(fns["bicycle_step_unclipped"].map(K)(x, u, dt, 0.7, 0.9))
    for k in range(K):
        np.testing.assert_allclose(got[:, k], bike.step(x[:, k], u[:, k], dt[k]), rtol=0, atol=1e-12)
    clipped = fns["bicycle_step"].map(K)(x, u, dt, 0.7, 0.9, 0.46, -3.0, 2.0, 3.0)
    np.testing.assert_allclose(got, np.asarray(clipped), rtol=0, atol=1e-12)
    ode = fns["bicycle_ode"].map(K)
    np.testing.assert_allclose(rk4(lambda s: np.asarray(ode(s, u, 0.7, 0.9)), x, dt), got, rtol=0, atol=1e-12)
    got = np.asarray(fns["unicycle_step_unclipped"].map(K)(x[:3], w, 2.0, dt))
    for k in range(K):
        np.testing.assert_allclose(got[:, k], uni.step(x[:3, k], [w[k]], dt[k]), rtol=0, atol=1e-12)
    ode = fns["unicycle_ode"].map(K)
    np.testing.assert_allclose(rk4(lambda s: np.asarray(ode(s, w, 2.0)), x[:3], dt), got, rtol=0, atol=1e-12)
    # outside the bounds they do not clip (the smooth model): a_max exceeded, v beyond v_max
    assert float(fns["bicycle_step_unclipped"]([0, 0, 0, 2.9], [5.0, 0.0], 1.0, 0.7, 0.9)[3]) == 7.9
    entries = manifest(T=2, N=2, B=1)["functions"]
    c = {k["on"]: k for k in entries["bicycle_step_unclipped"]["constraints"]}
    assert set(c) == {"control", "state", "next_state"}
    assert c["control"]["lower"] == [-3.0, -0.46] and c["next_state"]["upper"] == [None, None, None, 2.0]
    assert [k["on"] for k in entries["bicycle_ode"]["constraints"]] == ["control", "state"]
    assert entries["unicycle_ode"]["constraints"][0]["upper"] == 0.6
    assert entries["bicycle_rollout_unclipped"]["constraints"][1]["columns"] == "1:"


SIGNATURE = Path(__file__).resolve().parent / "data" / "export_signature.json"
"""The export's interface as checked in (:func:`escortopt.export.signature`); rewrite it
after a deliberate change with ``ESCORTOPT_WRITE_SIGNATURE=1 pytest tests/test_export.py -k
signature``, which refuses unless FORMAT_VERSION is new."""


def _digest(sig):
    import hashlib
    import json

    return hashlib.sha256(json.dumps(sig["functions"], sort_keys=True).encode()).hexdigest()


def _dump(snap):
    """The snapshot as JSON, one line per input or output (a change is one line of a diff)."""
    import json

    lines = ["{", f' "format_version": {snap["format_version"]},', ' "functions": {']
    for i, (name, fn) in enumerate(snap["functions"].items()):
        lines.append(f"  {json.dumps(name)}: {{")
        for kind in ("inputs", "outputs"):
            rows = [f"    {json.dumps(io)}" for io in fn[kind]]
            lines += [f'   "{kind}": [', ",\n".join(rows), "   ]" + ("," if kind == "inputs" else "")]
        lines.append("  }" + ("," if i < len(snap["functions"]) - 1 else ""))
    lines += [" },", f' "history": {json.dumps(snap["history"], sort_keys=True)}', "}"]
    return "\n".join(lines) + "\n"


def test_the_export_signature_is_the_checked_in_snapshot():
    """Every exported function's inputs and outputs (names, shapes, defaults) are the
    snapshot's, and the snapshot's digest is the one recorded for FORMAT_VERSION: a change
    without a new version fails here, and every version has its changelog entry."""
    import json
    import os

    from escortopt.export import FORMAT_VERSION, signature

    current = signature()
    snap = json.loads(SIGNATURE.read_text())
    history = dict(snap["history"])
    if os.environ.get("ESCORTOPT_WRITE_SIGNATURE") and current["functions"] != snap["functions"]:
        assert str(FORMAT_VERSION) not in history, \
            f"the interface changed but FORMAT_VERSION is still {FORMAT_VERSION}: bump it first"
        history[str(FORMAT_VERSION)] = _digest(current)
        snap = {**current, "history": history}
        SIGNATURE.write_text(_dump(snap))
    changed = sorted(n for n in set(current["functions"]) | set(snap["functions"])
                     if current["functions"].get(n) != snap["functions"].get(n))
    assert not changed, (f"the exported interface of {changed} is not the snapshot's: bump FORMAT_VERSION in "
                         "escortopt/export.py, add its entry to docs/export-interface.md and rewrite the snapshot "
                         "(see SIGNATURE in this file)")
    assert snap["format_version"] == FORMAT_VERSION
    assert history[str(FORMAT_VERSION)] == _digest(snap), "the snapshot was edited without a new FORMAT_VERSION"
    assert len(set(history.values())) == len(history)  # each version a different interface
    log = (Path(__file__).resolve().parents[1] / "docs" / "export-interface.md").read_text()
    for version in range(1, FORMAT_VERSION + 1):
        assert f"\n### Version {version}\n" in log, f"docs/export-interface.md has no entry for version {version}"
