import subprocess
import sys

import cv2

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
