import os
import subprocess
import sys

import cv2
import pytest

import rendering as R
from diffnav.cli import main


def test_help_runs():
    r = subprocess.run([sys.executable, "-m", "diffnav.cli", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "render" in r.stdout and "bench" in r.stdout


def test_render_writes_a_picture(tmp_path, capsys):
    out = tmp_path / "view.png"
    assert main(["--no-cache", "render", "--camera", "lateral", "--width", "16", "--height", "12", "--out", str(out)]) == 0
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    assert img is not None and img.shape[1] == 2 * img.shape[0] * 16 // 12 and img.std() > 10
    assert "nearest object 0.300 m" in capsys.readouterr().out


@pytest.mark.parametrize("world", sorted(R.worlds.BUILDERS))
def test_render_default_pose_sees_each_world(world, tmp_path):
    out = tmp_path / "view.png"
    assert main(["--no-cache", "render", "--world", world, "--width", "64", "--height", "48", "--out", str(out)]) == 0
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    assert img.std() > 5  # not a uniform picture


def test_run_prints_one_json_object_and_writes_results(tmp_path, capsys):
    import json

    import numpy as np

    out = tmp_path / "run"
    assert main(["--no-cache", "run", "surface", "--quick", "--json", "--out", str(out)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["task"] == "surface" and res["pass"] and {c["name"] for c in res["checks"]} == {
        "max_slope_error_deg", "max_tilt_error_deg", "max_range_error"}
    assert set(res["reference"]) == {c["name"] for c in res["checks"]} and res["versions"]["diffnav"]
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["metrics"] == res["metrics"] and saved["params"]["peering.baseline"] > 0
    assert np.load(out / "signals.npz")["slope"].shape == (2,)
    for f in ("top_down.png", "figure.png"):
        assert cv2.imread(str(out / f)) is not None
    # the alias, and a failing check's exit status
    assert main(["--no-cache", "task", "surface", "--quick", "--no-files", "--set", "peering.baseline=0.001"]) == 1


@pytest.mark.parametrize("argv, message", [
    (["run", "maze"], "task name must be one of"),
    (["run", "centring", "--set", "centring.gain=99"], r"centring.gain = 99 is outside its range \[0, 20\]"),
    (["run", "centring", "--set", "centring.gian=1"], "unknown parameter 'centring.gian'"),
    (["run", "centring", "--set", "centring.gain=nan"], "must be a finite number"),
    (["run", "centring", "--robots", "0"], "--robots must be an integer >= 1"),
    (["run", "surface", "--video"], "open-loop experiment"),
    (["run", "centring", "--params-file", "/nonexistent.json"], "cannot be read"),
    (["tune", "centring", "--params", "centring.gian"], "unknown parameter 'centring.gian'"),
    (["tune", "centring", "--optimizer", "newton"], "--optimizer must be one of"),
    (["tune", "--resume", "/nonexistent"], "no config.json there"),
    (["tune"], "TASK is required"),
    (["tune", "obstacle", "--grid", "centring.gain"], "--grid must be NAME=V1,V2"),
    (["tune", "obstacle", "--grid", "centring.gain=1,x"], "--grid must be NAME=V1,V2"),
    (["tune", "obstacle", "--grid", "centring.gain=1,99"], r"--grid: centring.gain must be values in \[0, 20\]"),
    (["tune", "obstacle", "--random", "4", "--bounds", "centring.gain=1:30"], r"--bounds: centring.gain must be"),
    (["tune", "obstacle", "--grid", "centring.gain=1", "--random", "4"], "give one"),
    (["tune", "obstacle", "--random", "0"], "--random must be an integer >= 1"),
    (["tune", "obstacle", "--random", "4", "--bounds", "centring.gain=3"], "--bounds must be NAME=LO:HI"),
    (["tune", "obstacle", "--grid", "centring.gain=1,2", "--bounds", "centring.gain=1:3"],
     "--bounds applies to --random and to descending, not to --grid"),
    (["tune", "obstacle", "--bounds", "centring.gain=1:30"], r"--bounds: centring.gain must be \(low, high\)"),
    (["tune", "obstacle", "--bounds", "centring.gian=1:3"], "--bounds: unknown parameter 'centring.gian'"),
    (["tune", "obstacle", "--params", "centring.gain", "--bounds", "centring.damping=1:3"],
     "--bounds: 'centring.damping' is not among the tuned names centring.gain"),
    (["tune", "obstacle", "--bounds", "centring.gain=3:5"], r"centring.gain = 2 starts outside its tuning range \[3, 5\]"),
    (["tune", "frontal", "--set", "frontal.blur=0.5"], r"frontal.blur = 0.5 starts outside its tuning range \[1, 3\] px"),
    (["render", "--x", "nan"], "--x must be a finite number"),
    (["render", "--width", "0"], "--width must be an integer >= 1"),
    (["render", "--out", "v.xyz"], "--out must end in one of"),
    (["--devices", "0", "tasks"], "--devices"),
    (["bench", "nothing"], "invalid choice"),
    (["bench", "step", "--robots", "0"], "--robots must be an integer >= 1"),
    (["bench", "step", "--tasks", "centring,maze"], "--tasks: unknown task 'maze'"),
    (["bench", "tune", "--fast"], "unrecognized arguments: --fast"),
    (["run", "obstacle", "--option", "randomise"], "--option expects name=value"),
    (["run", "obstacle", "--option", "dynamics=mjx"], "--option expects name=value"),
    (["run", "obstacle", "--option", "colour=red"], "--option: obstacle takes no such option"),
    (["run", "obstacle", "--option", "randomise=1"], "randomise must be True or False"),
    (["run", "obstacle", "--option", "x_spread=inf"], "--option x_spread: the value must be a finite number"),
    (["tune", "obstacle", "--option", "offset_spread=0.5", "--random", "2"], "offset_spread must be a number in"),
    (["tune", "surface", "--sigma", "0.1"], "--sigma and --pairs need --gradient smoothed"),
    (["tune", "surface", "--gradient", "smoothed", "--pairs", "0"], "--pairs must be an integer >= 1"),
    (["tune", "surface", "--gradient", "smoothed", "--sigma", "-1"], "--sigma must be"),
])
def test_bad_arguments_get_one_line_and_exit_status_2(argv, message, capsys, tmp_path, monkeypatch):
    """... and leave no folder behind (``runs/...`` in the working directory)."""
    import re

    monkeypatch.chdir(tmp_path)
    try:
        code = main(["--no-cache", *argv])
    except SystemExit as exc:  # argparse's own checks
        code = exc.code
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and re.search(message, err), err
    assert not os.listdir(tmp_path), os.listdir(tmp_path)


@pytest.mark.slow  # 10-12 s: the default run's 10-minute budget (a fresh clone: 9 m 21 s)
def test_tune_writes_params_a_loss_curve_and_resumes(tmp_path, capsys):
    import json

    out = tmp_path / "tune"
    argv = ["--no-cache", "tune", "surface", "--quick", "--iters", "2", "--every", "1", "--no-progress", "--out", str(out)]
    assert main(argv) == 0
    assert json.loads((out / "history.json").read_text())["loss"].__len__() == 2
    params = json.loads((out / "params.json").read_text())
    assert params["tuned"] == ["peering.baseline"] and cv2.imread(str(out / "loss.png")) is not None
    err = capsys.readouterr().err  # the surface task's planes are fixed: said in one line
    assert "note: surface: the validation worlds are the training worlds" in err and "Warning" not in err, err
    before = {f: (out / f).read_bytes() for f in ("config.json", "checkpoint.pkl")}
    assert main(argv) == 2  # a folder holding a run is not written over
    err = capsys.readouterr().err
    assert f"--out {str(out)!r} already holds a run (config.json): continue it with --resume" in err, err
    assert {f: (out / f).read_bytes() for f in before} == before
    assert main(["--no-cache", "tune", "--resume", str(out), "--iters", "3", "--no-progress", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["iterations"] == 3 and len(json.loads((out / "history.json").read_text())["loss"]) == 3
    assert main(["--no-cache", "run", "surface", "--quick", "--no-files", "--params-file", str(out / "params.json")]) == 0


@pytest.mark.slow  # about 10 s
def test_tune_by_the_smoothed_gradient_saves_its_options_and_resumes(tmp_path, capsys):
    """``--gradient smoothed --sigma S --pairs K``: saved in config.json, taken again by
    --resume (the same fingerprint: the checkpoint continues)."""
    import json

    out = tmp_path / "tune"
    argv = ["--no-cache", "tune", "surface", "--quick", "--iters", "2", "--every", "1", "--no-progress", "--out",
            str(out), "--gradient", "smoothed", "--sigma", "0.1", "--pairs", "2"]
    assert main(argv) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert (cfg["gradient"], cfg["sigma"], cfg["pairs"]) == ("smoothed", 0.1, 2)
    capsys.readouterr()
    assert main(["--no-cache", "tune", "--resume", str(out), "--iters", "3", "--no-progress", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    import math

    assert res["iterations"] == 3 and all(map(math.isfinite, json.loads((out / "history.json").read_text())["grad_norm"]))


def test_video_of_a_short_closed_loop_run(tmp_path):
    out = tmp_path / "v"
    assert main(["--no-cache", "run", "centring", "--robots", "1", "--steps", "6", "--video", "--out", str(out)]) in (0, 1)
    cap = cv2.VideoCapture(str(out / "video.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 7 and int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)) == 720


def test_version(capsys):
    import diffnav

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and diffnav.__version__ in capsys.readouterr().out


def test_render_ring_strip_marks_bearings(tmp_path):
    out = tmp_path / "ring.png"
    assert main(["--no-cache", "render", "--camera", "ring", "--out", str(out)]) == 0
    img = cv2.imread(str(out))
    assert img.shape[1] == 720 and img.shape[0] == 62 and (img[40:46, :, 2] > 200).sum() > 0  # red ticks


def test_tasks_lists_every_task(capsys):
    import tasks

    assert main(["--no-cache", "tasks"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in out] == tasks.list_tasks()


def test_tune_searches_a_grid_writes_params_and_resumes(tmp_path, capsys):
    import json

    out = tmp_path / "search"
    argv = ["--no-cache", "tune", "surface", "--quick", "--grid", "peering.baseline=0.004,0.008", "--every", "1",
            "--no-progress", "--json", "--out", str(out)]
    assert main(argv) == 0
    res = json.loads(capsys.readouterr().out)
    hist = json.loads((out / "history.json").read_text())
    assert res["search"] == "grid" and res["points"] == 2 and len(hist["val_loss"]) == 2
    assert res["best_val_loss"] == min(hist["val_loss"] + [res["start_val_loss"]])
    assert cv2.imread(str(out / "loss.png")) is not None
    saved = (out / "search.pkl").read_bytes()
    assert main(argv) == 2 and (out / "search.pkl").read_bytes() == saved  # not written over
    assert "already holds a run (config.json)" in capsys.readouterr().err
    assert main(["--no-cache", "tune", "--resume", str(out), "--no-progress", "--json"]) == 0  # nothing left to do
    again = json.loads(capsys.readouterr().out)
    assert again["best_val_loss"] == res["best_val_loss"] and again["points"] == 2
    assert main(["--no-cache", "run", "surface", "--quick", "--no-files", "--params-file", str(out / "params.json")]) in (0, 1)


def test_task_options_parse_to_constructor_keywords():
    from diffnav.cli._common import get_task, parse_options

    assert parse_options(["randomise=true", "soft_edges=False", "x_spread=0.2", "n=3", "side=left"]) == {
        "randomise": True, "soft_edges": False, "x_spread": 0.2, "n": 3, "side": "left"}
    t = get_task("obstacle", option_items=["randomise=true", "x_spread=0.1"], dynamics="kinematic")
    assert t.randomise and t.x_spread == 0.1 and not t.soft_edges


def test_tune_states_where_a_tasks_gradient_is_not_reliable(tmp_path, capsys, monkeypatch):
    """Before descending, ``diffnav tune`` prints the task's ``gradient_note`` (obstacle and
    clutter: measured unreliable, naming a search); none for a task whose gradient is right."""
    import tasks
    from diffnav import tune as T

    notes = {name: tasks.get(name).gradient_note for name in tasks.list_tasks()}
    assert {n for n, v in notes.items() if v} == {"obstacle", "clutter"}
    assert all("--random" in notes[n] for n in ("obstacle", "clutter"))

    def interrupted(*args, **kwargs):  # stop where the descent would start (no compilation)
        raise KeyboardInterrupt

    monkeypatch.setattr(T, "tune", interrupted)
    for name, expect in (("obstacle", True), ("centring", False)):
        assert main(["--no-cache", "tune", name, "--quick", "--no-progress", "--out", str(tmp_path / name)]) == 130
        err = capsys.readouterr().err
        assert (f"note: {name}: " in err) is expect, err


def test_a_failing_first_start_exits_without_waiting_for_the_compile(tmp_path):
    """``diffnav tune`` whose first batch fails its start check prints the error and exits
    with status 2 at once: not once the step's background compile is done (held here for
    10 minutes, beyond the subprocess's timeout)."""
    script = tmp_path / "held.py"
    script.write_text(
        "import time, numpy as np, jax, tasks\n"
        "from diffnav import cli\n"
        "compile_ = jax.stages.Lowered.compile\n"
        "def held(self, *a, **k):\n"
        "    time.sleep(600)\n"
        "    return compile_(self, *a, **k)\n"
        "jax.stages.Lowered.compile = held\n"
        "cls = type(tasks.get('centring'))\n"
        "cls.starts = lambda self, key, n, worlds: np.tile(np.array([[0.3, 5.0, 0.0]], np.float32), (n, 1))\n"
        f"cli.entry(['--no-cache', 'tune', 'centring', '--iters', '1', '--robots', '2', '--steps', '4',\n"
        f"           '--no-progress', '--out', {str(tmp_path / 'out')!r}])\n")
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert "start pose" in lines[-1] and lines[-1].startswith("diffnav tune: error:"), r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()  # the folder it made, holding nothing but its config, removed
