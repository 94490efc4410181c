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
    assert main(["render", "--camera", "lateral", "--width", "16", "--height", "12", "--out", str(out)]) == 0
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    assert img is not None and img.shape[1] == 2 * img.shape[0] * 16 // 12 and img.std() > 10
    assert "nearest object 0.300 m" in capsys.readouterr().out


@pytest.mark.parametrize("world", sorted(R.worlds.BUILDERS))
def test_render_default_pose_sees_each_world(world, tmp_path):
    out = tmp_path / "view.png"
    assert main(["render", "--world", world, "--out", str(out)]) == 0  # 64x48: the plane's 1 cm noise needs it
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    assert img.std() > 5  # not a uniform picture


def test_task_through_the_registry_prints_json(capsys):
    import json

    assert main(["task", "surface", "--quick", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["task"] == "surface" and res["pass"] and {c["name"] for c in res["checks"]} == {
        "max_slope_error_deg", "max_tilt_error_deg", "max_range_error"}
    assert main(["task", "maze"]) == 2


def test_tasks_lists_every_task(capsys):
    import tasks

    assert main(["tasks"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in out] == tasks.list_tasks()
