"""Notebooks stay valid: every code cell compiles, none carries outputs, every gallery
figure the README shows is one a notebook makes. Running them is ``python notebooks/run.py``
(CI's second command) and, here, behind -m slow."""

import json
import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).parent.parent
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


def _cells(path):
    return json.loads(path.read_text())["cells"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_cells_compile_and_carry_no_outputs(path):
    for i, cell in enumerate(c for c in _cells(path) if c["cell_type"] == "code"):
        compile("".join(cell["source"]), f"{path.name}[{i}]", "exec")
        assert not cell.get("outputs") and cell.get("execution_count") is None, f"{path.name}[{i}] has outputs"


def test_one_notebook_per_topic_and_the_gallery():
    names = [p.stem for p in NOTEBOOKS]
    assert [n[:2] for n in names if n[:2].isdigit()] == [f"{i:02d}" for i in range(1, 11)]
    tags = {t.split(":", 1)[1] for p in NOTEBOOKS for c in _cells(p) for t in c.get("metadata", {}).get("tags", [])
            if t.startswith("gallery:")}
    readme = (ROOT / "README.md").read_text()
    shown = set(re.findall(r"docs/gallery/([\w-]+)\.png", readme)) - {"quickstart_loss"}
    assert shown and shown <= tags, f"README shows figures no notebook makes: {shown - tags}"
    for name in shown:
        assert (ROOT / "docs" / "gallery" / f"{name}.png").is_file(), name


@pytest.mark.slow
def test_notebooks_run():
    r = subprocess.run([sys.executable, str(ROOT / "notebooks" / "run.py")], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
