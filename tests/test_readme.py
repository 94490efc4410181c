"""Every Python snippet in the README runs as written (each in a fresh namespace)."""

import pathlib
import re

import pytest

README = (pathlib.Path(__file__).parent.parent / "README.md").read_text()
SNIPPETS = re.findall(r"```python\n(.*?)```", README, flags=re.S)


def test_readme_has_snippets():
    assert len(SNIPPETS) >= 4


@pytest.mark.parametrize("i", range(len(SNIPPETS)), ids=lambda i: f"snippet{i}")
def test_readme_snippet_runs(i):
    exec(compile(SNIPPETS[i], f"README.md[python {i}]", "exec"), {"__name__": f"readme_{i}"})  # noqa: S102


def test_the_readme_test_command_is_what_ci_runs():
    ci = (pathlib.Path(__file__).parent.parent / ".ci" / "run").read_text()
    command = next(line for line in ci.splitlines() if "pytest" in line and not line.startswith("#"))
    blocks = re.findall(r"```bash\n(.*?)```", README, flags=re.S)
    assert any(command.strip() == b.strip() for b in blocks), command
