"""The command line end to end: reproduce on a short horizon, run, errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import error_cases  # noqa: F401  (first: it loads the topic modules)
from error_cases_deploy import altered_copy
from sparselqg.cli import main
from sparselqg.studies.outputs import MARKER

ROOT = Path(__file__).resolve().parents[1]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def check_image(path: Path):
    data = path.read_bytes()
    assert data.startswith(PNG_SIGNATURE), path
    import matplotlib.image

    img = matplotlib.image.imread(path)
    assert img.shape[0] > 100 and img.shape[1] > 100
    assert np.ptp(img) > 0                            # not a blank canvas


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("rep") / "results"
    rc = main(["reproduce", "--out", str(out), "--rollouts", "40", "--horizon", "30",
               "--quiet"])
    assert rc == 0
    return out


def test_reproduce_writes_everything(reproduced):
    names = {p.name for p in reproduced.iterdir()}
    for stem in ("fig2_sensor_usage", "fig3_adaptive_lambda", "fig4_trajectories"):
        assert f"{stem}.png" in names and f"{stem}.pdf" in names
        check_image(reproduced / f"{stem}.png")
        assert (reproduced / f"{stem}.pdf").read_bytes().startswith(b"%PDF")
    assert {"summary.json", "report.md", "designs"} <= names
    assert [n for n in names if n.startswith(".")] == [MARKER]   # no temporary files left
    assert sorted(p.name for p in (reproduced / "designs").iterdir()) == [
        "adaptive.npz", "lambda_0.npz", "lambda_1000.npz", "lambda_50.npz"]
    assert "designs" in json.loads((reproduced / MARKER).read_text())["files"]


def test_a_saved_design_runs_an_agent_and_matches_the_summary(reproduced):
    """Each designs/<case>.npz holds the design, the strategy, the game and the
    observations: an agent runs from it alone, and its usage is the summary's."""
    import sparselqg as sl

    summary = json.loads((reproduced / "summary.json").read_text())
    for case, numbers in summary["cases"].items():
        design = sl.load_design(reproduced / "designs" / f"{case}.npz")
        np.testing.assert_array_equal(np.array(design.sensor_usage()),
                                      np.array(numbers["sensor_usage"]))
        agent = sl.AgentEstimator.from_file(reproduced / "designs" / f"{case}.npz", agent=2,
                                            x0_mean=np.zeros(12))
        x_hat, u = agent.step(0, np.zeros(agent.measurement_size(0)))
        assert x_hat.shape == (12,) and u.shape == (2,)


def test_show_prints_a_short_summary_of_a_saved_design(reproduced, capsys):
    import sparselqg as sl

    path = reproduced / "designs" / "lambda_50.npz"
    design = sl.load_design(path)
    assert main(["show", str(path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"{path}: design and strategy"
    assert lines[1] == f"method: {design.method}"
    assert lines[2] == f"engine: {design.engine}, penalty: paper, r_th: 0.5"
    assert lines[3] == (f"agents: 3 (R1..R3), horizon T = 30, sensor usage "
                        f"{design.overall_usage():.3f} overall")
    usage = design.sensor_usage()
    names = sl.scenarios.formation_game(horizon=30).observations.names
    for i in range(3):
        assert lines[5 + i] == f"  R{i + 1}: " + ", ".join(
            f"{name} {u:.3f}" for name, u in zip(names[i], usage[i], strict=True))
    assert lines[-1] == "strategy: NashStrategy(N=3, T=30, n=12, m=6)"
    assert len(lines) == 9


@pytest.mark.parametrize("damage, message", [
    (lambda path, out: out.write_bytes(path.read_bytes()[: path.stat().st_size // 2]),
     "is truncated or not a sparselqg file"),
    (altered_copy, "was altered or damaged: its checksum does not match"),
], ids=["truncated", "altered"])
def test_show_refuses_a_damaged_design_of_a_run_in_one_line(reproduced, tmp_path, damage,
                                                            message):
    damage(reproduced / "designs" / "lambda_50.npz", tmp_path / "d.npz")
    proc = subprocess.run([sys.executable, "-m", "sparselqg", "show", "d.npz"],
                          capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and message in proc.stderr, proc.stderr


def test_summary_schema(reproduced):
    s = json.loads((reproduced / "summary.json").read_text())
    assert set(s["cases"]) == {"lambda_0", "lambda_50", "lambda_1000", "adaptive"}
    assert s["parameters"]["seed"] == 0 and s["parameters"]["rollouts"] == 40
    assert "version" in s
    for case in s["cases"].values():
        usage = np.array(case["sensor_usage"])
        assert usage.shape == (3, 3) and ((0 <= usage) & (usage <= 1)).all()
        for key in ("mean_trace_Sigma_post", "mean_cost", "std_cost", "expected_cost"):
            assert len(case[key]) == 3 and all(np.isfinite(case[key]))
    assert np.all(np.array(s["cases"]["lambda_0"]["sensor_usage"]) == 1.0)
    # usage of a sensor is a multiple of 1/T (convention 13: fractions of the T control steps)
    steps = np.array(s["cases"]["lambda_50"]["sensor_usage"]) * 30
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)


def test_mean_costs_agree_with_expected_costs(reproduced):
    s = json.loads((reproduced / "summary.json").read_text())
    for case in s["cases"].values():
        mean, std, exact = (np.array(case[k]) for k in ("mean_cost", "std_cost",
                                                        "expected_cost"))
        assert np.all(np.abs(mean - exact) <= 5 * std / np.sqrt(40))


def test_report_states_each_claim(reproduced):
    text = (reproduced / "report.md").read_text()
    for claim in ("Claim (i)", "Claim (ii)", "Claim (iii)", "Control-adaptive"):
        assert claim in text
    assert text.count("supported**") >= 4


def test_reproduce_is_byte_for_byte_deterministic(reproduced, tmp_path):
    again = tmp_path / "again"
    assert main(["reproduce", "--out", str(again), "--rollouts", "40", "--horizon", "30",
                 "--quiet"]) == 0
    assert (again / "summary.json").read_bytes() == (reproduced / "summary.json").read_bytes()
    assert (again / "report.md").read_bytes() == (reproduced / "report.md").read_bytes()


def test_existing_results_are_kept_without_force(reproduced, capsys):
    before = (reproduced / "summary.json").read_bytes()
    rc = main(["reproduce", "--out", str(reproduced), "--rollouts", "5", "--horizon", "5",
               "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and "--force" in err
    assert (reproduced / "summary.json").read_bytes() == before


def test_force_replaces_results(tmp_path):
    out = tmp_path / "r"
    assert main(["reproduce", "--out", str(out), "--rollouts", "5", "--horizon", "5",
                 "--quiet"]) == 0
    assert main(["reproduce", "--out", str(out), "--rollouts", "6", "--horizon", "5",
                 "--quiet", "--force"]) == 0
    assert json.loads((out / "summary.json").read_text())["parameters"]["rollouts"] == 6


@pytest.mark.parametrize("argv, word", [
    (["reproduce", "--rollouts", "0"], "rollouts"),
    (["reproduce", "--seed", "-1"], "seed"),
    (["reproduce", "--r-th", "1.5"], "r-th"),
    (["reproduce", "--solver", "gurobi"], "solver"),
    (["run", "does-not-exist.toml"], "does-not-exist.toml"),
    (["show", "does-not-exist.npz"], "does-not-exist.npz"),
    (["show"], "FILE.npz"),
    (["frobnicate"], "frobnicate"),
])
def test_user_errors_are_one_line_and_exit_2(argv, word, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "sparselqg", *argv], capture_output=True,
                          text=True, cwd=tmp_path, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert word in lines[0]
    assert "Traceback" not in proc.stderr


def test_internal_error_is_one_line_with_a_log(monkeypatch, capsys):
    import sparselqg.cli as cli

    def boom(args):
        raise RuntimeError("kaboom")

    monkeypatch.setitem(cli.COMMANDS, "reproduce", boom)
    assert cli.main(["reproduce"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "kaboom" in err
    log = Path(err.split("full log in ")[1])
    assert "Traceback" in log.read_text()
    log.unlink()


def test_run_builtin_and_custom_scenarios(tmp_path):
    out = tmp_path / "custom"
    assert main(["run", str(ROOT / "scenarios" / "two_player_partial.toml"), "--out", str(out),
                 "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    case = s["cases"]["case"]
    assert np.array(case["sensor_usage"]).shape == (2, 2)
    check_image(out / "fig2_sensor_usage.png")


def test_run_prints_a_results_summary_unless_quiet(tmp_path, capsys):
    scenario = str(ROOT / "scenarios" / "two_player_partial.toml")
    assert main(["run", scenario, "--out", str(tmp_path / "a")]) == 0
    printed = capsys.readouterr().out.splitlines()
    case = json.loads((tmp_path / "a" / "summary.json").read_text())["cases"]["case"]
    assert printed[0].startswith(f"{case['regularization']}: sensor usage "
                                 f"{case['overall_sensor_usage']:.3f} (R1 ")
    assert printed[1] == ("  expected cost " + ", ".join(
        f"R{i + 1} {c:,.2f}" for i, c in enumerate(case["expected_cost"]))
        + f"; total {sum(case['expected_cost']):,.2f}")
    assert printed[2].startswith("  Monte Carlo mean cost (")
    written = "(designs/, fig2_sensor_usage.pdf, fig2_sensor_usage.png, summary.json)"
    assert printed[3] == f"results written to {tmp_path / 'a'}/ {written}"
    assert main(["run", scenario, "--out", str(tmp_path / "b"), "--quiet"]) == 0
    assert capsys.readouterr().out.splitlines() == [
        f"results written to {tmp_path / 'b'}/ {written}"]


def test_run_prints_a_nonlinear_summary_unless_quiet(tmp_path, capsys):
    pytest.importorskip("jax")
    scenario = tmp_path / "unicycle.toml"
    scenario.write_text('[nonlinear]\nscenario = "unicycle"\nhorizon = 20\n', encoding="utf-8")
    assert main(["run", str(scenario), "--out", str(tmp_path / "a")]) == 0
    printed = capsys.readouterr().out.splitlines()
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert printed[0].startswith(f"unicycle: converged in {summary['iterations']} iterations")
    assert printed[-1] == (f"results written to {tmp_path / 'a'}/ "
                           "(summary.json, trajectory.png)")


def test_the_progress_bar_says_the_kernels_compile_on_a_cold_cache(monkeypatch, capsys):
    from sparselqg.studies import engine

    monkeypatch.setattr(engine, "at_a_terminal", lambda stream: True)
    monkeypatch.setattr(engine, "kernels_cached", lambda: False)
    done = {}
    engine.run_tasks(lambda task: task, [1, 2], done.__setitem__, describe=str,
                     in_process=True, progress="demo", show_progress=True)
    assert engine.COMPILING in capsys.readouterr().err and done == {0: 1, 1: 2}
    monkeypatch.setattr(engine, "kernels_cached", lambda: True)
    engine.run_tasks(lambda task: task, [1], done.__setitem__, describe=str,
                     in_process=True, progress="demo", show_progress=True)
    assert engine.COMPILING not in capsys.readouterr().err


def test_show_needs_no_matplotlib(reproduced):
    """A robot's machine shows a design without the [plots] extra."""
    code = ("import sys; sys.modules['matplotlib'] = None\n"
            "from sparselqg.cli import main\n"
            f"sys.exit(main(['show', {str(reproduced / 'designs' / 'adaptive.npz')!r}]))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "strategy: NashStrategy(N=3, T=30, n=12, m=6)" in proc.stdout


def test_progress_bars_only_at_a_terminal(monkeypatch, capsys):
    """A log file or a pipe gets no progress bar's carriage-return frames (issue 32)."""
    from sparselqg.studies import engine

    for terminal in (False, True):
        monkeypatch.setattr(engine, "at_a_terminal", lambda stream, t=terminal: t,
                            raising=False)
        engine.run_tasks(lambda task: task, [1, 2], lambda k, r: None, describe=str,
                         in_process=True, progress="demo", show_progress=True)
        assert ("demo:" in capsys.readouterr().err) == terminal


# ----------------------------------------------------------------------------- issue 32


def test_scenarios_lists_every_shipped_file(capsys):
    """``sparselqg scenarios`` lists the files shipped in the package, each with its
    command and one line, and where they are; the list and the folder agree."""
    from sparselqg.studies.cases import SHIPPED, shipped_file

    folder = shipped_file("formation").parent
    assert sorted(p.stem for p in folder.glob("*.toml")) == sorted(SHIPPED)
    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[:2] for line in lines[:-1]] == [
        [name, reader] for name, (reader, _) in SHIPPED.items()]
    assert str(folder) in lines[-1]


def test_run_and_sweep_take_a_shipped_name(tmp_path, monkeypatch):
    """``sparselqg run two_player_partial`` runs the shipped file, from any folder, into
    sparselqg-results/two_player_partial; a sweep's name is the sweep command's."""
    from sparselqg.studies.cases import scenario_path, shipped_file

    monkeypatch.chdir(tmp_path)
    assert main(["run", "two_player_partial", "--quiet"]) == 0
    summary = json.loads((tmp_path / "sparselqg-results" / "two_player_partial"
                          / "summary.json").read_text())
    assert summary["cases"]["case"]["sensor_usage"]
    assert scenario_path("sweep_example", "sweep") == shipped_file("sweep_example")
    assert scenario_path("./formation") == Path("./formation")      # a path stays a path
    assert scenario_path("mine.toml") == Path("mine.toml")


def test_show_json(reproduced, capsys):
    import sparselqg as sl

    path = reproduced / "designs" / "lambda_50.npz"
    design = sl.load_design(path)
    assert main(["show", "--json", str(path)]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["contents"] == ["design", "strategy"]
    assert shown["strategy"] == {"N": 3, "T": 30, "n": 12, "m": 6}
    assert (shown["design"]["agents"], shown["design"]["horizon"]) == (3, 30)
    assert shown["design"]["overall_usage"] == design.overall_usage()
    assert list(shown["design"]["sensor_usage"]["R1"].values()) == list(
        design.sensor_usage()[0])


def test_every_command_is_described_in_one_vocabulary():
    """Every subcommand has a description; the options that several commands share are
    written with the same metavar (issue 32, item 3)."""
    from sparselqg.cli import build_parser

    metavars = {"--out": "DIR", "--rollouts": "N", "--seed": "S", "--horizon": "T",
                "--scheduler": "ADDRESS", "--workers": "K"}
    commands = build_parser()._subparsers._group_actions[0].choices
    assert set(commands) >= {"reproduce", "run", "sweep", "compare", "show", "scenarios"}
    for name, parser in commands.items():
        assert parser.description, name
        for action in parser._actions:
            for option in set(action.option_strings) & set(metavars):
                assert action.metavar == metavars[option], (name, option)


def test_compare_in_this_process_is_scheduler_in_process(monkeypatch, capsys):
    """``--scheduler in-process`` as in ``sweep``; ``--workers 0`` still works and says it
    is deprecated."""
    import sparselqg.studies.compare as compare_module
    from sparselqg.studies.cases import shipped_file

    asked = []
    monkeypatch.setattr(compare_module, "compare", lambda *a, **kw: asked.append((a, kw))
                        or Path("out"))
    assert main(["compare", "--scheduler", "in-process"]) == 0
    assert "deprecated" not in capsys.readouterr().err
    assert main(["compare", "--workers", "0"]) == 0
    assert capsys.readouterr().err == ("sparselqg: warning: --workers 0 is deprecated: use "
                                       "--scheduler in-process\n")
    assert [(kw["scheduler"], kw["workers"]) for _, kw in asked] == [(None, 0), (None, 0)]
    assert main(["compare", "two_player_partial"]) == 0      # a shipped scenario's name
    assert asked[-1][0][0] == str(shipped_file("two_player_partial"))
