"""Every sweep study is a :class:`escortopt.studies.runner.StudyModule`, and :func:`escortopt.studies.runner.run_study`
does the shared tail of a study's command in order (on a fake study, its sweep faked)."""

import argparse
import importlib
from pathlib import Path

import pytest

from escortopt import ConfigError
from escortopt.studies import cli, runner
from escortopt.studies.runner import Outputs, Plan, StudyModule, run_study

CUSTOM = {"solvers"}
"""Studies whose command is their own ``run(args)``: the solver study runs its open loop
before its (optional) sweep, in the store, with its own interrupt handling."""


@pytest.mark.parametrize("name", cli.STUDIES)
def test_every_sweep_study_satisfies_the_protocol(name):
    module = importlib.import_module(f"escortopt.studies.{name}")
    assert isinstance(module, StudyModule) != (name in CUSTOM)
    assert callable(module.run)


class FakeStudy:
    NAME = "fake"
    HELP = "a fake study"

    def __init__(self, calls: list[str]):
        self.calls = calls

    def add_arguments(self, parser) -> None:
        parser.add_argument("--envs", type=int, default=1)

    def plan(self, args) -> Plan:
        self.calls.append("plan")
        return Plan(lambda: self.calls.append("specs") or ["spec"], context="the config")

    def before_sweep(self, args, store, specs) -> None:
        assert store.path == Path(args.out) / "results.jsonl" and specs == ["spec"]
        self.calls.append("before")

    def records_of(self, specs, by_key):
        self.calls.append("records_of")
        return [{**r, "tags": {"case": specs[0]}} for r in by_key.values()]

    def outputs(self, args, plan, records) -> Outputs:
        self.calls.append("outputs")
        assert plan.context == "the config" and records == [{"key": "k", "x": 1, "tags": {"case": "spec"}}]

        def more() -> Outputs:
            self.calls.append("more")
            assert (Path(args.out) / "summary.csv").is_file()  # the first phase's files are written first
            return Outputs(csvs={"more.csv": [{"y": 2}]}, figure=figure, printed=["table", "more"],
                           wrote=["summary.csv"], status=1)

        def figure(path: Path) -> Path:
            self.calls.append("figure")
            path.write_bytes(b"png")
            return path

        return Outputs(csvs={"summary.csv": [{"x": r["x"]} for r in records]},
                       texts={"episodes/a.json": "{}"}, printed=["never"], more=more)


def _args(out: Path, **kw) -> argparse.Namespace:
    return argparse.Namespace(out=str(out), resume=False, fresh=False, workers=1, engine="local", address=None,
                              quiet=True, **kw)


def test_the_runner_does_the_tail_in_order(tmp_path, monkeypatch, capsys):
    calls: list[str] = []

    def sweep(args, specs, store):
        calls.append("sweep")
        return {"k": {"key": "k", "x": 1}}

    monkeypatch.setattr(runner, "run_specs", sweep)
    out = tmp_path / "fake"
    assert run_study(FakeStudy(calls), _args(out)) == 1
    assert calls == ["plan", "specs", "before", "sweep", "records_of", "outputs", "more", "figure"]
    assert (out / "summary.csv").read_text() == "x\n1\n"
    assert (out / "more.csv").read_text() == "y\n2\n" and (out / "episodes" / "a.json").read_text() == "{}"
    assert capsys.readouterr().out == f"table\nmore\nwrote {out / 'summary.csv'}, {out / 'fake.png'}\n"


def test_the_runner_lists_every_file_by_default(tmp_path, monkeypatch, capsys):
    class Plain(FakeStudy):
        def outputs(self, args, plan, records) -> Outputs:
            return Outputs(csvs={"a.csv": [{"x": 1}]}, texts={"b.md": "b\n"}, printed=["t"])

    monkeypatch.setattr(runner, "run_specs", lambda args, specs, store: {})
    out = tmp_path / "plain"
    assert run_study(Plain([]), _args(out)) == 0
    assert capsys.readouterr().out == f"t\nwrote {out / 'a.csv'}, {out / 'b.md'}\n"


def test_a_store_to_refuse_is_refused_before_the_specs_are_built(tmp_path, monkeypatch):
    calls: list[str] = []
    monkeypatch.setattr(runner, "run_specs", lambda *a: calls.append("sweep") or {})
    out = tmp_path / "fake"
    out.mkdir()
    (out / "results.jsonl").write_text("")
    with pytest.raises(ConfigError, match="--resume"):
        run_study(FakeStudy(calls), _args(out))
    assert calls == ["plan"]
