"""The ``skyrail`` command line as a user meets it: real processes, exit codes, files written."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from studio.run.cluster import free_port

CONTRACT_KEYS = {"shot", "ticks", "dt", "drones", "safety", "plant", "smoothness", "framing", "rails", "visibility",
                 "timing", "latency_ms", "margin_m", "cut", "cut_clean_share", "best_single_camera_clean_share"}


def skyrail(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "studio.cli", *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
def test_sim_writes_the_report_of_the_contract(tmp_path):
    out = tmp_path / "report"
    r = skyrail("sim", "fig3-rail-warp", "--out", str(out))
    assert r.returncode == 0, r.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == CONTRACT_KEYS
    assert metrics["ticks"] == 320 and metrics["drones"] == ["cam1"]
    assert set(metrics["safety"]) == {"min_subject_clearance", "min_obstacle_clearance", "min_drone_separation_m",
                                      "slack_max", "input_bound_violations", "state_bound_violations",
                                      "solver_out_of_bounds"}
    assert metrics["safety"]["min_subject_clearance"] >= 1.0
    assert metrics["safety"]["state_bound_violations"] == 0
    assert metrics["plant"] == {"name": "ideal", "noise": 0.0, "latency_ms": 0.0}
    assert set(metrics["timing"]) == {"solve_ms", "round_ms", "missed_deadlines", "solver_failures", "qp_not_converged"}
    for png in ("top.png", "side.png", "framing.png", "solve_times.png"):
        assert (out / png).stat().st_size > 1000
    assert str(out / "metrics.json") in r.stdout
    # one camera: on air from the start to the end, and the program is its picture
    assert metrics["cut"] == [{"t": 0.0, "camera": "cam1", "reason": metrics["cut"][0]["reason"]}]
    assert (out / "program.mp4").stat().st_size > 1000 and "cut: 1 shot(s) on air" in r.stdout


@pytest.mark.slow
def test_demo_runs_the_built_in_shot(tmp_path):
    r = skyrail("demo", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["shot"] == "two actors, two cameras" and metrics["drones"] == ["cam1", "cam2"]
    assert metrics["safety"]["min_subject_clearance"] >= 1.0
    assert metrics["safety"]["min_drone_separation_m"] >= 0.8


@pytest.mark.parametrize("body, key", [
    ('name = "x"\n[[drones]]\nname = "a"\nstart = [0, 0, 2]\nrail = [[0, 0, 2]]\n'
     '[[drones.framing]]\nsubject = "s"\n[[subjects]]\nname = "s"\n', "drones[0].rail"),
    ('name = "x"\nbogus = 1\n', "bogus"),
])
def test_a_bad_shot_file_is_one_line_and_exit_2(tmp_path, body, key):
    f = tmp_path / "bad.toml"
    f.write_text(body)
    r = skyrail("sim", str(f), "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(f) in lines[0] and key in lines[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("args", [("bench", "--drones", "0"), ("bench", "--horizon", "1"), ("sim",), ("nonsense",)])
def test_bad_flags_exit_2(args):
    r = skyrail(*args)
    assert r.returncode == 2 and r.stderr.strip()


def test_a_shipped_shots_name_wins_over_a_folder_of_that_name(tmp_path, monkeypatch):
    from protocol.shot import resolve_shot

    (tmp_path / "demo").mkdir()  # e.g. an output folder called "demo" where the command runs
    monkeypatch.chdir(tmp_path)
    assert resolve_shot("demo").name == resolve_shot(None).name


def test_a_command_imports_only_what_it_runs_and_help_lists_every_command():
    """``skyrail coordinator`` (and the other services a studio starts by the dozen) parse their flags without loading
    the planner, the report's plots or the director's web server; ``skyrail --help`` builds no command's flags, and
    the whole command line (every command's flags, as tests and docs build it) lists the same commands."""
    from studio import cli

    probe = ("import sys; from studio import cli; a = cli.build_parser(cli._command_of(sys.argv[1:])).parse_args("
             "sys.argv[1:]); print(a.command, sorted(m for m in {MODS} if m in sys.modules))")
    heavy = ["agent.mpcc.planner", "matplotlib", "scipy.interpolate", "studio.director.app", "studio.report.plots"]
    for argv, loaded in ((["coordinator", "--shot", "demo"], []), (["scene", "--shot", "demo"], []),
                         (["agent", "--shot", "demo", "--drone", "cam1"], ["agent.mpcc.planner", "scipy.interpolate"])):
        r = subprocess.run([sys.executable, "-c", probe.replace("{MODS}", repr(heavy)), *argv],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        assert r.stdout.split(None, 1) == [argv[0], f"{sorted(loaded)}\n"], r.stdout
    names = list(cli.COMMANDS)
    whole = cli.build_parser()
    listed = next(a for a in whole._actions if isinstance(a, cli.argparse._SubParsersAction))
    assert list(listed.choices) == names and len(names) == 21
    assert cli._command_of(["-v", "agent", "--shot", "demo"]) == "agent" and cli._command_of(["--help"]) == ""
    help_text = subprocess.run([sys.executable, "-m", "studio.cli", "--help"], capture_output=True, text=True,
                               timeout=60).stdout
    assert all(name in help_text for name in names) and "the token ring and the shot clock" in help_text
    assert "--drone" in subprocess.run([sys.executable, "-m", "studio.cli", "agent", "--help"], capture_output=True,
                                       text=True, timeout=60).stdout


@pytest.mark.parametrize("command, args, needle", [
    ("view", ["--port", "70000"], "must be between 0 and 65535"),
    ("view", ["--port", "web"], "expected a port number"),
    ("bebop-emulator", ["--telemetry-hz", "0"], "must be a positive number"),
    ("bebop-emulator", ["--port", "-1"], "must be between 0 and 65535"),
    ("replay", ["x.mcap", "--speed", "nan"], "must be a positive number"),
])
def test_shared_flag_types_refuse_bad_values_with_one_line(command, args, needle):
    r = subprocess.run([sys.executable, "-m", "studio.cli", command, *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and needle in r.stderr, r.stderr


@pytest.mark.slow
def test_eval_prints_a_table_and_writes_its_report(tmp_path):
    out = tmp_path / "ev"
    r = skyrail("eval", "--families", "occlusion", "--seeds", "0-2/2", "--jobs", "2", "--uncompiled", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "occlusion" in r.stdout and "overall" in r.stdout and "safety" in r.stdout
    report = json.loads((out / "eval.json").read_text())
    assert report["cases"] == 2 and report["seeds"] == [0, 2] and report["plant"] == "ideal"
    fam = report["families"]["occlusion"]
    assert fam["safety"] == {"passed": 2, "of": 2}
    assert {r["seed"] for r in report["records"]} == {0, 2}
    for seed in ("000", "002"):
        case = out / "cases" / "occlusion" / seed
        for f in ("main.toml", "visibility-off.toml", "main.metrics.json", "contact_sheet.png", "top.png"):
            assert (case / f).stat().st_size > 100
    again = skyrail("sim", str(out / "cases" / "occlusion" / "002" / "main.toml"), "--out", str(tmp_path / "sim"))
    assert again.returncode == 0, again.stderr   # a case opens in sim
    page = (out / "index.html").read_text()
    assert "Worst cases" in page and "cases/occlusion/000/contact_sheet.png" in page


def test_eval_refuses_bad_flags_with_one_line(capsys):
    """The command line's own entry point (``skyrail eval`` in one process: the same parse and the same exit code)."""
    from studio import cli

    for flags, words in ((["--seeds", "9-3"], "--seeds"), (["--families", "nope"], "unknown family nope"),
                         (["--jobs", "0"], "--jobs"), (["--set", "weights.image"], "--set"),
                         (["--plant", "jsbsim"], "--plant"), (["--wind", "3"], "rotorpy")):
        try:
            code = cli.main(["eval", *flags, "--out", "/nonexistent/never"])
        except SystemExit as exc:   # argparse's refusal of a flag's value
            code = exc.code
        err = capsys.readouterr().err
        assert code == 2 and words in err.strip().splitlines()[-1], (flags, err)   # the last line says what is wrong


def test_eval_settings_apply_to_every_case(tmp_path):
    from studio.evaluation.evaluate import apply_overrides, parse_override

    key = parse_override("weights.input_rate=[0, 0, 0, 0, 0, 0]")
    shot = apply_overrides({"name": "x", "weights": {"image": 3.0}}, [key, parse_override("options.mutual_visibility=false")])
    assert shot["weights"] == {"image": 3.0, "input_rate": [0, 0, 0, 0, 0, 0]}
    assert shot["options"] == {"mutual_visibility": False}


def test_eval_builds_its_solvers_where_the_cases_will_look_for_them(tmp_path):
    """The eval's pre-build is the shots' own: a cache folder or a horizon set with --set is the one built for (it
    built every shape into the default folder, from the family's file before the settings, and the cases then
    compiled their own again)."""
    from agent.codegen import default_cache_dir
    from studio.evaluation.evaluate import _builds, parse_override

    plain = _builds(["occlusion", "crossing"], [0, 1])
    assert plain and {folder for _, folder in plain} == {""}
    assert len({shape.neighbours for shape, _ in plain}) >= 2   # the crossings fly 2-4 drones
    moved = _builds(["occlusion"], [0], [parse_override(f'solver.cache_dir="{tmp_path}"'),
                                        parse_override("horizon=15")])
    assert [(shape.horizon, folder) for shape, folder in moved] == [(15, str(tmp_path))]
    assert _builds(["occlusion"], [0], [parse_override("solver.compiled=false")]) == []
    assert str(tmp_path) != str(default_cache_dir())


def test_the_live_mode_with_no_router_says_in_one_line_how_to_start_one(tmp_path):
    r = subprocess.run([sys.executable, "-m", "studio.cli", "director", "fig4-crossing", "--port", str(free_port()),
                        "--connect", f"tcp/127.0.0.1:{free_port()}", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "cannot open a Zenoh session" in lines[0], r.stderr
    assert "skyrail demo SHOT --realtime --director" in lines[0] and "--author" in lines[0]
