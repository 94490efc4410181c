"""Two processes on loopback (``jax.distributed``, Gloo on the CPU) run a task and a tuning
loop as one: each computes its share of the robots; process 0 prints the same result as a
single process does."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

import pytest

from diffnav import distributed


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _diffnav(*args, processes: int = 1, timeout: float = 600):
    """Run ``diffnav ARGS`` as ``processes`` processes; (stdout, stderr, status) of each."""
    env = {**os.environ, "DIFFNAV_NO_CACHE": "1"}
    base = [sys.executable, "-m", "diffnav.cli"]
    if processes == 1:
        cmds = [base + list(args)]
    else:
        port = _port()
        cmds = [base + ["--coordinator", f"127.0.0.1:{port}", "--num-processes", str(processes), "--process-id", str(i)]
                + list(args) for i in range(processes)]
    procs = [subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env) for c in cmds]
    try:
        outs = [p.communicate(timeout=timeout) for p in procs]
    finally:
        for p in procs:
            p.kill()
    return [(o, e, p.returncode) for (o, e), p in zip(outs, procs)]


@pytest.mark.slow
def test_a_task_run_by_two_processes_equals_one():
    """centring, quick (2 robots: one a process), 250 steps: the same metrics; process 0
    prints exactly one JSON object (the collectives' own messages go to stderr), process 1
    nothing."""
    args = ("run", "centring", "--quick", "--json", "--no-files")
    (one, _, s1), = _diffnav(*args)
    (out0, err0, st0), (out1, err1, st1) = _diffnav(*args, processes=2)
    assert st0 == st1 == s1 == 0, (err0[-2000:], err1[-2000:])
    assert out1 == ""
    a, b = json.loads(one), json.loads(out0)
    assert b["robots"] == 2 and a["pass"] and b["pass"]
    for k, v in a["metrics"].items():
        assert b["metrics"][k] == pytest.approx(v, rel=1e-4, abs=1e-6), k


@pytest.mark.slow
def test_tuning_by_two_processes_equals_one(tmp_path):
    """Two iterations of tuning the centring gain (quick: 2 robots, validation on 2): the same
    tuned value and losses; only process 0 writes files."""
    args = ("tune", "centring", "--quick", "--iters", "2", "--json", "--no-progress")
    (one, _, s1), = _diffnav(*args, "--out", str(tmp_path / "one"))
    (out0, err0, st0), (_, err1, st1) = _diffnav(*args, "--out", str(tmp_path / "two"), processes=2)
    assert st0 == st1 == s1 == 0, (err0[-2000:], err1[-2000:])
    a, b = json.loads(one), json.loads(out0)
    for k, v in a["tuned"].items():
        assert b["tuned"][k] == pytest.approx(v, rel=1e-4), k
    assert b["best_val_loss"] == pytest.approx(a["best_val_loss"], rel=1e-4)
    assert sorted(os.listdir(tmp_path / "two")) == sorted(os.listdir(tmp_path / "one"))


def test_bad_process_arguments_are_refused():
    with pytest.raises(ValueError, match="coordinator must be 'host:port'"):
        distributed.initialize("localhost", 2, 0)
    with pytest.raises(ValueError, match="process_id must be an integer in"):
        distributed.initialize("localhost:1234", 2, 2)
    with pytest.raises(ValueError, match="num_processes must be an integer"):
        distributed.initialize("localhost:1234", 0, 0)
    (out, err, status), = _diffnav("--coordinator", "127.0.0.1:1", "run", "centring", timeout=60)
    assert status == 2 and "needs --num-processes" in err and "Traceback" not in err
