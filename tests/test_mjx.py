"""The MJX body (``diffnav.robot.mjx_body.MJXDrive``): against CPU MuJoCo on the same
model, beside the kinematic body on the centring task, differentiable, bad input."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import rendering as R
import tasks
from diffnav import robot as rb
from diffnav.robot import params as P
from diffnav.robot.mjx_body import MJXDrive

SCENE = R.worlds.corridor(6.0, 0.6, capacity=R.Capacity.only(walls=2, planes=1))


def _circle(turn=0.5, horizon=40):
    robot = rb.Robot((rb.CruiseSpeed(), rb.ConstantTurn()), body=MJXDrive(), horizon=horizon)
    return robot, P.replace(robot.default_params(), {"turn.rate": turn})


@pytest.mark.slow
def test_mjx_agrees_with_cpu_mujoco_through_a_wall_contact():
    """A robot turning left at 0.5 rad/s from the corridor's midline meets the left wall
    (after about 2.5 s) and pushes along it: the MJX poses against ``mujoco.mj_step`` on
    the same model (the scene's geometry written into its MJCF) and commands, every control
    step (4 s). Measured: within 2 mm in position and 0.012 rad in heading (MJX runs in
    float32: the heading drifts 1e-4 rad a step apart while turning)."""
    robot, p = _circle()
    body = robot.body
    _, sig = jax.jit(rb.rollout)(robot, p, SCENE, jax.random.PRNGKey(0), jnp.array([0.5, 0.0, 0.0]))
    assert bool(sig.collided[-1]), (float(np.max(np.asarray(sig.pose[:, 1]))), float(np.min(np.asarray(sig.clearance))))
    m = mujoco.MjModel.from_xml_string(body.mjcf(SCENE, robot.dt, geometry=True))
    d = mujoco.MjData(m)
    d.qpos[:3] = [0.5, 0.0, body.wheel_radius]
    d.qvel[0] = 0.12
    d.qvel[6:8] = 0.12 / body.wheel_radius
    poses = []
    for v, w in zip(np.asarray(sig.speed_command), np.asarray(sig.turn_command)):
        half = body.track / 2
        d.ctrl[:] = [(v - w * half) / body.wheel_radius, (v + w * half) / body.wheel_radius]
        for _ in range(body.substeps):
            mujoco.mj_step(m, d)
        q = d.qpos
        poses.append([q[0], q[1], np.arctan2(2 * (q[3] * q[6] + q[4] * q[5]), 1 - 2 * (q[5] ** 2 + q[6] ** 2))])
    poses = np.asarray(poses)
    ours = np.asarray(sig.pose, np.float64)
    assert np.max(np.abs(ours[:, :2] - poses[:, :2])) < 2e-3
    assert np.max(np.abs(ours[:, 2] - poses[:, 2])) < 2e-2


@pytest.mark.slow
def test_mjx_and_kinematic_centring_side_by_side():
    """The centring task (quick: two robots a quarter width off the midline) with either
    body: both settle on the midline within the reference, their paths within 3 cm."""
    kin = tasks.get("centring").run(quick=True)
    mjx = tasks.get("centring", dynamics="mjx").run(quick=True)
    assert kin.passed and mjx.passed, (kin.summary(), mjx.summary())
    a, b = np.asarray(kin.signals.pose), np.asarray(mjx.signals.pose)
    assert float(np.abs(a[..., 1] - b[..., 1]).max()) < 0.03  # lateral: the same transient
    assert float(np.abs(b[:, -1, 0] / a[:, -1, 0] - 1).max()) < 0.03  # along: the wheel servos lag a little


@pytest.mark.slow
def test_mjx_rollout_derivative_in_forward_mode_matches_finite_differences():
    """d(final x) / d(cruise speed) over 20 steps of a straight run by ``jax.jvp`` (MJX's
    solver is a ``while_loop``: forward mode only): about the run's time, 2 s."""
    robot, p = _circle(turn=0.0, horizon=20)

    def final_x(speed):
        q = P.replace(p, {"cruise.speed": speed})
        return rb.rollout(robot, q, SCENE, jax.random.PRNGKey(0), jnp.array([0.5, 0.0, 0.0]))[1].pose[-1, 0]

    _, g = jax.jit(lambda s: jax.jvp(final_x, (s,), (jnp.ones(()),)))(jnp.asarray(0.12))
    f = jax.jit(final_x)
    fd = (float(f(0.125)) - float(f(0.115))) / 0.01
    assert np.isfinite(float(g)) and float(g) == pytest.approx(fd, rel=0.05) and 1.5 < fd < 2.2, (float(g), fd)


@pytest.mark.slow
def test_tuning_with_the_mjx_body_by_forward_mode():
    """``gradient="auto"`` takes forward mode with the MJX body (reverse mode cannot pass its
    solver); measured: gain 0.2 -> 0.56 in six iterations, validation 0.0344 -> 0.0237 (twelve
    iterations: the gain peaks at 0.70, validation 0.0221; gradient norms 0.04 to 1e5)."""
    from diffnav import tune

    task = tasks.get("centring", dynamics="mjx")
    _, p = task.setup(quick=True)
    poor = p.replace(centring=p.centring.replace(gain=0.2))
    res = tune.tune(task, names=("centring.gain",), params=poor, learning_rate=0.5, iterations=6, robots=4,
                    val_robots=4, horizon=60, progress=False)
    assert float(res.params.centring.gain) > 0.4  # twice the start, towards the better gains
    assert res.best_val_loss < 0.75 * res.start_val_loss
    assert not any(res.history["skipped"])


def test_bad_mjx_options_and_dynamics():
    with pytest.raises(ValueError, match="MJXDrive.substeps"):
        MJXDrive(substeps=0)
    with pytest.raises(ValueError, match="MJXDrive.radius"):
        MJXDrive(radius=-1.0)
    with pytest.raises(ValueError, match="dynamics must be"):
        tasks.get("centring", dynamics="bullet")
    with pytest.raises(ValueError, match="open-loop"):
        tasks.get("peering", dynamics="mjx")
    from diffnav import tune

    with pytest.raises(ValueError, match="reverse mode does not pass MJX"):
        tune.tune(tasks.get("centring", dynamics="mjx"), names=("centring.gain",), iterations=1, progress=False,
                  gradient="reverse")
    with pytest.raises(ValueError, match="gradient must be one of"):
        tune.tune(tasks.get("centring"), names=("centring.gain",), iterations=1, progress=False, gradient="fd")


def test_the_command_line_refuses_mjx_for_an_open_loop_task(capsys):
    from diffnav.cli import main

    assert main(["--no-cache", "run", "peering", "--dynamics", "mjx", "--no-files"]) == 2
    err = capsys.readouterr().err
    assert "open-loop" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
