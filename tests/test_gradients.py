"""Rollout gradients against central finite differences over a sweep of a parameter."""

import jax
import pytest

import tasks
from diffnav import gradcheck


def test_centring_gain_sweep_matches_finite_differences():
    """The centring task's batch loss (4 robots, 60 steps) over the gain's useful range, 0.2
    to 5: within 5 % of the central difference, or of 1e-3 where the loss is flat (its
    gradient is -0.065 at 0.2 and crosses zero between 3 and 4). Measured (started 1.5 m
    in, 2026-12-21): 0.2-2 within 0.02 %, 4 and 5 within 1.3 %, 3: 4.1e-5 off a gradient
    of -5.6e-4. History: with a 1-unit
    acceptance and box windows the error was 178 % at 1.5, 2e5 at 2 and 5e12 at 4
    (aliased detail and window edges made the image-speed estimate wiggle with rotation);
    with the 2-unit acceptance and Hann windows 35 % at 3; and until the lateral speeds
    took the known rotation out of the ring by an FFT shift before I2A (instead of
    starting I2A from it), their estimate answered a rotation by 0.1-0.7 rad/s per rad,
    and in the cruise task the gradient grew several-fold a step (1e21 at gain 5)."""
    pts = gradcheck.sweep(tasks.get("centring"), "centring.gain", [0.2, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0], robots=4,
                          horizon=60, floor=1e-3)
    for p in pts:
        assert p.error < 0.05, p


def test_sweep_averages_the_gradient_over_the_difference_interval():
    """``samples=K``: the gradient averaged over the midpoints of K equal parts of the
    central difference's interval (the point gradient kept beside it). Measured on the
    surface experiment's peering baseline at 1 cm (64 x 48 px, 5 cm texture, before the
    task's 128 x 96 px and 1 cm texture): point gradient -0.01476, averaged over three
    points -0.01375, central difference -0.01384 (6.6 % and 0.7 % off)."""
    import numpy as np

    task = tasks.get("surface", cases=((-60.0, 0.0),), levels=1)
    (p,) = gradcheck.sweep(task, "peering.baseline", [0.01], robots=1, samples=3)
    assert p.error < 0.05, p
    lo, hi = np.float32(0.01 - 1e-4), np.float32(0.01 + 1e-4)
    mids = float(lo) + (np.arange(3) + 0.5) * (float(hi) - float(lo)) / 3
    singles = gradcheck.sweep(task, "peering.baseline", list(mids), robots=1)
    assert p.gradient == pytest.approx(np.mean([q.point for q in singles]), rel=1e-5)
    assert p.point == singles[1].point or abs(p.point - singles[1].point) < 1e-4 * abs(p.point)  # the middle one
    with pytest.raises(ValueError, match="samples must be an integer >= 1"):
        gradcheck.sweep(task, "peering.baseline", [0.01], robots=1, samples=0)


@pytest.mark.slow  # about 2 minutes: 32 robots, 17 values, each 10 forward-mode rollouts
def test_cruise_gradients_by_every_tuned_parameter_match_differences():
    """The cruise task (random corridors 0.2-1.2 m, textures, starts; 32 robots, 100 steps)
    by each tuned parameter over its useful range: within 5 % of central differences, or of
    1e-4 where the loss is flat (gradient averaged over 8 points of the 1 % interval).
    Measured: centring gain 0.2-5 within 0.9 %; blur and set point within 3.5 %. Beyond a
    blur of 4 the robots are nearly blind and some hit a wall after a chaotic approach (the
    loss 15x higher at 5 than at 4): there the contact time is rough in the blur and the
    gradient 35-87 % off (blur 5 and 6). History:
    33 % off at gain 5 (8 robots) from two discrete events: robots started 1 m into the
    corridor turned far enough at high gains that a lateral window saw past the wall's end
    (the loss jumped by 3 % between gains 1e-4 apart), and a robot hitting a wall stopped
    at the start of the next step (the loss jumped as the contact crossed a step; blur 6:
    23 % off). The corridor robot's 3 s damping amplified estimate noise at gain 5 (16-20 %
    off at 3 s, 0.1 % at the task's 1.5 s)."""
    task = tasks.get("cruise")
    sweeps = {"centring.gain": [0.2, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0], "ring.blur": [0.5, 1.0, 1.5, 3.0, 4.0],
              "speed.setpoint": [0.5, 0.75, 1.0, 1.5, 2.0]}
    for name, values in sweeps.items():
        for p in gradcheck.sweep(task, name, values, robots=32, floor=1e-4, samples=8):
            assert p.error < 0.05, (name, p)


@pytest.mark.slow  # about a minute and a half: 4 robots, 11 values
def test_moving_grating_and_centring_damping_sweeps_match_differences():
    """The moving-grating task (4 robots, 300 steps) by the centring gain and damping, and
    the centring task by its damping over the useful range (below 1.5 s the robots weave
    into the walls: the loss is 0.078 at 1 s and 0.12 at 0.5 s against 0.0033 at 1.5 s):
    within 5 % of central differences. The grating's loss (the settled ratios' squared
    error, 1.4e-5) hardly depends on the gain: at 1 % steps its differences are float32
    scatter (1e-9 between neighbouring 0.1 % steps; the gradient at gain 1 agrees with a
    line through 21 losses over +-2 % within 1.4 % but with the 1 % difference only within
    7 %), so the gain is checked at 10 % steps and the damping at 3 %. Measured: gain 0.5 /
    1 / 2 within 1.1 / 0.1 / 2.5 %; damping 0.5-6 within 3.6 %; the centring damping 1.5-10
    within 1.8 %. Above a gain of 2 the loss is flat (it changes by 3 % of itself over the
    gain's whole value) and the gradient and the 10 % difference differ by 1e-8 of it (12
    and 8 % at gains 3 and 5): not checked there."""
    sweeps = [("moving_grating", "centring.gain", [0.5, 1.0, 2.0], 0.1, 8),
              ("moving_grating", "centring.damping", [0.5, 1.0, 3.0, 6.0], 0.03, 4),
              ("centring", "centring.damping", [1.5, 2.0, 6.0, 10.0], 0.01, 4)]
    for tname, name, values, step, samples in sweeps:
        for p in gradcheck.sweep(tasks.get(tname), name, values, rel_step=step, samples=samples):
            assert p.error < 0.05, (tname, name, p)


@pytest.mark.slow  # about nine minutes (the tests' XLA level 0; two at the default): 13 robots' 900-step runs, 6 values
def test_bee_tunnel_gradients_match_differences_at_10_percent_steps():
    """The bee-tunnel task (13 robots, 900 steps) by its tunable parameters: its loss (the
    stop ratios' squared error, 5e-5) changes by 1e-9 to 1e-8 over 1 % steps, where
    differences are float32 scatter (ring blur 0.8 10 % off, reference step 1 11 %), so
    both are checked at 10 % steps, the gradient averaged over 8 points of each interval
    (no floor). Measured: blur 0.8 / 1.5 / 3 within 3.1 / 0.1 / 0.0 %; reference step 0.5
    / 1 / 1.5 within 0.1 / 1.1 / 0.2 %. (The centring gain is flat: 0.5-4 change the loss
    by under 1e-7 of its 5e-5, the robots staying centred in the narrow tunnels.)"""
    task = tasks.get("bee_tunnel")
    for name, values in (("ring.blur", [0.8, 1.5, 3.0]), ("lateral.ref_step", [0.5, 1.0, 1.5])):
        for p in gradcheck.sweep(task, name, values, rel_step=0.1, samples=8):
            assert p.error < 0.05, (name, p)


@pytest.mark.slow  # about five minutes: 4 robots, 330 steps, 2 values x 11 rollouts
def test_obstacle_gradient_stays_bounded_with_the_filtered_rate_term():
    """Not a match (the obstacle task's loss is chaotic at sub-per-cent steps; its module
    says so), a bound: with the rate term low-passed (0.5 s, the task's default) the
    pathwise gradient by the centring gain at 2 and 3, averaged over 8 points of each 1 %
    interval, stays the size of the loss's trend. Measured, four robots, at the point:
    1.1e-3 and -0.051 filtered (differences 8e-3 and -0.014); -0.32 and -4.4e3 unfiltered
    (eight robots: -4.5 and -121). A single point is a lottery at 3: one robot's point
    gradient over 9 gains within +-1 % swung between -7.7 and 9.4 (and -0.74 to 7.2 before
    the map's priors), their mean -0.18 (0.67)."""
    import numpy as np

    task = tasks.get("obstacle")
    for p in gradcheck.sweep(task, "centring.gain", [2.0, 3.0], samples=8):
        assert np.isfinite(p.loss) and abs(p.gradient) < 0.5, p


@pytest.mark.slow  # about 20-30 minutes (the tests' XLA level 0): 12 robots, 3 values, 11 forward-mode rollouts each through soft edges
def test_obstacle_soft_edges_variant_has_the_losss_sign():
    """Not yet a match, a bound: ``Obstacle(soft_edges=True, randomise=True)`` (soft-edged
    ring, the map's derivative kept; 12 random approaches) by the centring gain, the
    gradient averaged over 8 points of each 1 % interval: the loss's sign and within 60 %.
    Measured (the default XLA level): 5.6 / 7.1 / 47 % off at 0.5 / 1.5 / 2.5; before the
    map's priors (``clutter.ObstacleMap``: ``prior_baseline``, the motion's energy floor)
    18 / 970 / 8.8 %, the opposite sign at 1.5. The module docstring has the rest."""
    task = tasks.get("obstacle", soft_edges=True, randomise=True)
    for p in gradcheck.sweep(task, "centring.gain", [0.5, 1.5, 2.5], robots=12, samples=8):
        assert p.gradient * p.fd > 0 and p.error < 0.6, p


@pytest.mark.slow  # about 30 minutes (measured, quiet): 2 robots' 260-step runs with virtual peering in the loop, 13 values
def test_frontal_stop_gradients_match_differences():
    """The frontal stop by its tuned parameters, within 5 % of central differences (the
    blur's: or 1e-5, a tenth of its largest slope, at the loss's flat minimum near 2 px).
    Measured (the frontal range's agreement 0.15): softness 0.05 / 0.1 / 0.15 / 0.3 / 0.5 /
    0.75 / 1 m within 0.17 / 0.42 / 0.17 / 0.08 / 0.05 / 1.34 / 0.27 %, blur 0.8 / 1.2 / 1.6 /
    2 / 2.5 / 3 px within 0.65 / 0.57 / 1.44 / 2.7 / 0.41 / 0.27 % (with 0.2: a 1 m ramp 47 %).
    Before the centring's motion floor (0.1 rad/s) a robot standing at the wall kept turning on the
    ratio of two noises: 12-105x off at softness 0.05-0.1, 83 % at the default 0.15; before
    the frontal range's agreement check, 330 % at 0.5."""
    task = tasks.get("frontal")
    sweeps = {"stop.softness": ([0.05, 0.1, 0.15, 0.3, 0.5, 0.75, 1.0], 0.0), "frontal.blur": ([0.8, 1.2, 1.6, 2.0, 2.5, 3.0], 1e-5)}
    for name, (values, floor) in sweeps.items():
        for p in gradcheck.sweep(task, name, values, samples=4, floor=floor, quick=False):
            assert p.error < 0.05, (name, p)


@pytest.mark.slow  # about 22 minutes (the tests' XLA level 0): 25 robots' 480-step runs, 12 values, each 11 forward-mode rollouts
def test_odometry_gradients_match_differences():
    """The odometers' spread by its tuned parameters, within 5 % of central differences at
    3 % steps (1 % differences are float32 scatter here: at gain 0.3, -0.0444 at XLA's
    level 2 and -0.0408 at level 0, the gradient -0.0447 at both), the gradient averaged
    over 8 points of each interval. Measured (2026-12-21, the default XLA level): centring
    gain 0.036-2.25 within 1.2 % (0.3-2.25 within 0.7 %), ring blur 0.8-3 within 1.5 %; at
    2.5 the robots start to weave (10.6 % off; 30 % over 64 robots), at 3-4 they do
    (1.7-3.2x). Before the runs
    started 1.5 m in (``_corridor.START_X``; 0.3 m before), the lateral windows of robots
    turned toward the midline saw past the walls' start and the stop distances jumped by
    1e-4 m between gains 2.5e-3 apart, always the same way: 0.3-1 within 3.1 %, 1.5-2
    4.2-5.5 %, 2.5 9.5 %, and at 1.0 7.2 % over 64 robots; before the rate filter the gain
    exploded at 1.5 (1.6e9 against 1.3)."""
    task = tasks.get("odometry")
    sweeps = {"centring.gain": [0.1, 0.3, 0.7, 1.0, 1.5, 2.0, 2.25], "ring.blur": [0.8, 1.2, 1.5, 2.0, 3.0]}
    for name, values in sweeps.items():
        for p in gradcheck.sweep(task, name, values, rel_step=0.03, samples=8, quick=False):
            assert p.error < 0.05, (name, p)


@pytest.mark.slow  # about a minute
def test_speed_task_gradients_match_differences():
    """The speed-control task (a corridor tapering from 0.8 to 0.3 m, 100 steps) by its
    tuned parameters: within 5 % of central differences (or 1e-4). Measured: speed gain
    0.1-1 within 2.4 %, centring gain 0.5-5 within 1.8 %. Before: the robots started 0.2 m
    into the corridor and at high gains saw past the wall's end behind them (gain 3: 145 %
    off), and the corridor robot's 3 s damping fluttered at gains 4 and 5 (38x and 19x)."""
    task = tasks.get("speed")
    for name, values in {"centring.gain": [0.5, 2.0, 3.0, 4.0, 5.0], "speed.gain": [0.1, 0.3, 1.0]}.items():
        for p in gradcheck.sweep(task, name, values, robots=4, floor=1e-4, samples=4):
            assert p.error < 0.05, (name, p)


@pytest.mark.slow  # about 4 minutes: 16 robots, 11 values, each 11 forward-mode passes through the ray caster
def test_egomotion_gradients_by_every_tuned_parameter_match_differences():
    """The egomotion task (random rooms, poses and steps) by each tuned parameter, the
    rings' separation moving the cameras: within 5 % of central differences (gradient
    averaged over the 1 % interval). Measured: separation 0.015-0.08 within 0.2 %, blur
    0.5-4 and rotation step 0.01-0.1 within 1 %. Before soft edges (``Ring(soft_edges=True)``): separation 20, 205,
    7 and 119 % off at 0.015, 0.03, 0.05, 0.08 (silhouettes, box corners, wall corners and
    texture seams crossing rays made the loss jump). The rotation step at 3 % steps: at 0.01
    a 1 % step (1e-4 rad) is float32 scatter (the difference read 0.000367 and 0.000442 as
    the renders' order of operations changed, the gradient 0.0004183 both times; at 3 % and
    10 % steps 0.000421 and 0.000415)."""
    task = tasks.get("egomotion", randomise=True)
    sweeps = {"ring.separation": ([0.015, 0.03, 0.05, 0.08], 0.01), "ring.blur": ([0.5, 1.0, 2.0, 4.0], 0.01),
              "egomotion.rotation_step": ([0.01, 0.03, 0.1], 0.03)}
    for name, (values, step) in sweeps.items():
        for p in gradcheck.sweep(task, name, values, robots=16, floor=1e-4, samples=8, rel_step=step):
            assert p.error < 0.05, (name, p)


@pytest.mark.slow  # about a minute: 6 robots' 40-step paths, 6 values
def test_path_integration_gradients_match_differences():
    """The path-integration task (random rooms, four path shapes) by the rings' blur and the
    rotation step: within 5 % of central differences (or 1e-4). Measured: blur 0.5 / 1 / 4
    0.2 / 0.1 / 0.1 %; rotation step 0.035 / 0.1 0.3 / 0.0 %. With the coarse rotation's
    derivative cut (``coarse_motion`` under ``stop_gradient``, as before) the blur was 21
    and 4.8 % off at 0.5 and 1: two interpolation iterations do not forget their start.
    (The rotation step at 0.01 reads 11 % off a 1 % difference, whose signal, 8e-8, is
    within twenty times the loss's float32 scatter, 4e-9; a line through 41 losses over
    +-2 % agrees within 0.6 % in the egomotion task.)"""
    task = tasks.get("path_integration")
    for name, values in {"rings.blur": [0.5, 1.0, 4.0], "egomotion.rotation_step": [0.035, 0.1]}.items():
        for p in gradcheck.sweep(task, name, values, robots=6, floor=1e-4, samples=4):
            assert p.error < 0.05, (name, p)


@pytest.mark.slow  # about five minutes under load: 4 planes' 128 x 96 px peers, 6 values, each 10 forward-mode estimates
def test_surface_baseline_sweep_matches_finite_differences():
    """The surface task (four planes, the default 128 x 96 px and two pyramid levels) by
    the peering baseline over its useful range, 1 mm to 1 cm: within 5 % of central
    differences, the gradient averaged over 4 points of each interval. Measured: 0.1,
    0.07, 0.2, 0.5, 1.0 and 0.5 % at 1, 2, 3, 5, 7.5 and 10 mm. Beyond it the 1 cm texture
    moves by more than its period and the estimate fails (the loss 2.2 at 1.5 cm, 76 at 3
    cm, 8300 at 8 cm, against under 0.07 within it): 2 % at 1.5 cm, 4.4 % at 2 cm, 12 % at
    3 cm, 81 % at 8 cm. Between (2026-12-25): 2.2 % at 10.5 mm, then 90 / 8.9 / 144 % at 11 /
    11.5 / 12.5 mm, the loss rising from 9e-5 to 1e-3: the task's ``bounds`` end at 10.5 mm."""
    task = tasks.get("surface")
    for p in gradcheck.sweep(task, "peering.baseline", [0.001, 0.002, 0.003, 0.005, 0.0075, 0.01], samples=4,
                             quick=False):
        assert p.error < 0.05, p


@pytest.mark.slow  # about a minute: 8 worlds, three renders and two maps each
def test_locust_baseline_sweep_matches_finite_differences():
    """The locust test's loss (8 worlds, the box moved during the peer) by the baseline,
    0.5 to 2 cm: within 5 % of central differences (measured at 0.5 / 1 / 1.5 / 2 cm: 0.0 /
    0.3 / 0.4 / 3.1 % as the mean over the patches whose 3 x 3 neighbourhood sees the box;
    2.0 / 0.3 / 4.2 / 0.8 % as their median; at 0.5 / 1 / 2 cm 4.3 / 0.3 / 0.6 % as the
    median over those whose centre did; at 64 x 48 px and one level, where two patches saw
    the box away from its silhouette, 15 / 0.7 / 19 %)."""
    task = tasks.get("locust")
    for p in gradcheck.sweep(task, "peering.baseline", [0.005, 0.01, 0.02], robots=8, samples=4, floor=1e-4):
        assert p.error < 0.05, p


@pytest.mark.slow  # about 2 minutes: the peering task's forward-mode program through two renders and two maps
def test_peering_baseline_sweep_matches_finite_differences():
    """The peering task's loss (4 worlds of six panels from 0.3 to 3 m) by the baseline,
    1 to 5 cm: within 5 % of central differences (measured with the pre-peers at a ninth
    and a third of the baseline: 0.1, 0.1, 1.2, 2.0 and 0.5 %; texture of 1.8 px a period
    0.1, 1.3, 1.6, 0.5 and 3.4 %; a single 4-level peer 0.2, 0.1, 0.0, 2.0 and 0.5 %).
    Before the loss left out patches within their own image motion of an occlusion edge
    (``Peering._weight``), flow_field median-filtered its coarse levels and the task's I2A
    took 0.25 px reference steps: 94 % off at 3 cm and 229 % at 5 cm (patches straddling
    a panel's silhouette, patches a coarse level sent astray and patches aliased by a
    texture period jumped between the difference's two steps)."""
    task = tasks.get("peering")
    for p in gradcheck.sweep(task, "peering.baseline", [0.01, 0.02, 0.03, 0.04, 0.05], robots=4, samples=4,
                             floor=1e-4):
        assert p.error < 0.05, p


def test_sweep_refuses_values_outside_the_range():
    with pytest.raises(ValueError, match=r"centring.gain = 25.0 is outside its range \[0, 20\]"):
        gradcheck.sweep(tasks.get("centring"), "centring.gain", [25.0], robots=2, horizon=4)
    with pytest.raises(ValueError, match="unknown parameter 'centring.gian'"):
        gradcheck.sweep(tasks.get("centring"), "centring.gian", [1.0], robots=2, horizon=4)


def _random_params(base, n, rng):
    """``n`` per-robot parameter sets, each number drawn anywhere in its declared range
    (log-uniform where the range is positive, uniform where it includes 0)."""
    import math

    import numpy as np

    from diffnav.robot import params as P

    draws = {}
    for name, r in P.ranges(base).items():
        lo = r.low if r.low is not None else -10.0
        hi = r.high if r.high is not None else 10.0
        if lo > 0:
            draws[name] = np.exp(rng.uniform(math.log(lo), math.log(hi), n)).astype(np.float32)
        else:
            x = rng.uniform(lo, hi, n)
            if r.low_open:
                x = np.maximum(x, lo + 1e-3 * (hi - lo))
            draws[name] = x.astype(np.float32)
    return P.replace(jax.tree_util.tree_map(lambda x: np.broadcast_to(np.asarray(x, np.float32), (n,)), base), draws)


@pytest.mark.slow
def test_no_nan_over_1000_random_worlds_starts_and_parameters():
    """The cruise task (random widths, textures, start offsets and headings) with every
    parameter drawn anywhere in its declared range, one set per robot: 1000 robots in 10
    batches of 100, 100 steps; the loss and its gradient with respect to every robot's
    parameters are finite."""
    import numpy as np

    from diffnav.robot import Bundle
    from diffnav.robot import params as P
    from tasks.base import batched_rollout

    task = tasks.get("cruise")
    setup, p0 = task.setup(quick=True)
    rng = np.random.default_rng(0)

    @jax.jit
    def loss_and_grad(params, scenes, info, keys, starts):
        def f(p):
            sig = batched_rollout(setup, p, scenes, keys, starts, per_robot_params=True)
            return task.loss(Bundle({**sig, "world": info, "params": p}))

        return jax.value_and_grad(f)(params)

    for b in range(10):
        key = jax.random.PRNGKey(100 + b)
        w, s = task.batch(key, 100, setup)
        params = _random_params(p0, 100, rng)
        loss, g = loss_and_grad(params, w.scenes, w.info, jax.random.split(key, 100), s)
        assert np.isfinite(float(loss)), b
        for name, v in P.flatten(g).items():
            assert np.all(np.isfinite(np.asarray(v))), (b, name)


def _randomised(name):
    """The task ``name`` with ``randomise=True`` where it has the option (as ``tune``
    tells it: an attribute of the task)."""
    task = tasks.get(name)
    return tasks.get(name, randomise=True) if "randomise" in vars(task) else task


@pytest.mark.slow
@pytest.mark.parametrize("name", tasks.list_tasks())
def test_every_task_is_finite_over_random_worlds_and_parameters(name):
    """Every task, its worlds randomised where it can be (``randomise=True``), every
    parameter drawn anywhere in its declared range (one draw per batch: the tasks with
    their own ``simulate`` take shared parameters): the loss and its gradient by the
    tunable parameters (every parameter where a task names none; forward mode, as
    ``tune`` takes it) finite over 8 batches of 6
    robots (the bee tunnel: its 13). Measured over 50 batches of 20 robots on every task
    (2026-12-22): the moving grating's loss was NaN in 46 (a robot stopped at a wall:
    ``g / 0``), none elsewhere; the odometry gradient in 3, where weaving robots' derivative
    overflowed (in the randomised odometry task, 2026-12-25, this test's first batch),
    before ``tune`` bounded forward mode's tangents (``tune.bounded``)."""
    import numpy as np

    from diffnav import tune as T
    from diffnav.robot import params as P
    from tasks.base import Worlds

    task = _randomised(name)
    setup, p0 = task.setup(quick=True)
    setup = T.bounded(setup, "forward")  # as ``tune``'s step runs it
    p0 = P.as_arrays(p0)
    names = tuple(task.tunable or P.flatten(p0))  # no ``tunable``: every parameter, as ``tune``
    rng = np.random.default_rng(0)

    @jax.jit
    def run(params, scenes, info, starts, key):
        def f(z):
            return task.loss(task.simulate(setup, P.replace(params, z), Worlds(scenes, info), starts, key))

        return T.value_and_grad(f, {k: P.flatten(params)[k] for k in names}, gradient="forward")

    for b in range(8):
        key = jax.random.PRNGKey(1000 + b)
        w, s = task.batch(key, task.n_default if task.fixed_robots else 6, setup)
        draw = jax.tree_util.tree_map(lambda x: x[0], _random_params(p0, 1, rng))
        loss, g = run(draw, w.scenes, w.info, s, key)
        values = [float(loss)] + [float(v) for v in g.values()]
        assert np.all(np.isfinite(values)), (b, values, {k: float(v) for k, v in P.flatten(draw).items()})


@pytest.mark.slow  # about 6-7 minutes with two workers a case (frontal's softness 3, its blur 2; the bee tunnel's about 4 each)
@pytest.mark.parametrize("name,param,values,options", [
    ("speed", "centring.gain", [0.5, 2.0, 5.0], dict(robots=4, floor=1e-4, samples=4)),
    ("speed", "speed.gain", [0.1, 1.0], dict(robots=4, floor=1e-4, samples=4)),
    ("moving_grating", "centring.damping", [0.5, 3.0, 6.0], dict(rel_step=0.03, samples=4)),
    ("moving_grating", "centring.gain", [0.5, 1.0, 2.0, 3.0], dict(rel_step=0.1, samples=8, floor=2e-6)),
    ("centring", "centring.gain", [0.2, 1.0, 2.0, 5.0], dict(robots=4, floor=1e-3, samples=4)),
    ("centring", "centring.damping", [0.5, 3.0, 8.0], dict(robots=4, floor=1e-3, samples=4)),
    ("surface", "peering.baseline", [0.001, 0.01], dict(samples=4)),
    ("frontal", "frontal.blur", [1.0, 3.0], dict(floor=1e-4, samples=4)),
    ("frontal", "stop.softness", [0.05, 0.15, 0.5], dict(floor=1e-4, samples=4)),
    ("locust", "peering.baseline", [0.005, 0.01, 0.015, 0.02], dict(robots=4, floor=1e-4, samples=4)),
    ("odometry", "centring.gain", [0.3, 2.25], dict(rel_step=0.03, samples=8)),
    ("odometry", "ring.blur", [0.8, 3.0], dict(rel_step=0.03, samples=8)),
    ("bee_tunnel", "ring.blur", [0.8, 1.5, 3.0], dict(rel_step=0.1, samples=8)),
    ("bee_tunnel", "lateral.ref_step", [0.5, 1.0, 1.5], dict(rel_step=0.1, samples=8, floor=2e-6)),
])
def test_gradients_hold_on_randomised_worlds(name, param, values, options):
    """The worlds tuning with ``randomise=True`` descends (random widths, textures,
    gratings, planes and starts, seed 0): within 5 % of central differences where they
    were measured to hold (2026-12-22: speed 4.4 / 0.1 %, the grating's damping 0.1 %,
    centring's gain 2.5 %, surface 0.3 %; 2026-12-24: frontal's blur 1 / 3 px 2.5 / 0.2 %
    and softness 0.05 / 0.15 / 0.5 m 1.0 / 3.8 / 2.7 %, its 2 robots; the locust's
    baseline 0.5 / 1 / 1.5 / 2 cm 1.2 / 0.1 / 1.6 / 0.3 %, 4 robots, its box range the
    patches' mean; 2026-12-25: the grating's gain 0.5 / 1 / 2 / 3 0.1 / 11.0 / 0.4 / 1.2 %
    at 10 % steps, within 4.2 % of the floor 2e-6 at 1, where the loss is flat: slopes of
    1e-6 against 1.1e-3 at 0.5, the loss changing by 3e-4 of itself over +-10 %, and two
    compilations of the same loss disagreeing on that change by 12 % while, robot by robot,
    the gradient agreed within 1 % with a cubic through 21 losses; the odometry task's
    corridors, its 13 quick robots, 3 % steps: gain 0.1 / 0.3 / 0.7 / 1.5 / 2.25 0.6 / 0.7 /
    0.2 / 0.0 / 1.3 %, blur 0.8 / 1.5 / 3 0.5 / 0.4 / 0.1 %; the bee tunnel's random
    tunnels, its lateral speeds warm-started and linearised, 10 % steps: blur 0.8 / 1.5 / 3
    0.9 / 0.04 / 0.002 %, reference step 0.5 / 1 / 1.5 3.7 / 0.8 / 0.6 % at XLA's default level; at the tests'
    level 0 the difference at 0.5 read -1.10e-6 against -1.14e-6, the gradient -1.18e-6
    both times: the loss, 3.8e-5, changes by 3e-3 of itself over +-10 % of the step,
    where float32 sums of 13 robots' 900 steps disagree by that much; checked with a floor
    of 2e-6, the slopes' size, 4.0 % of it). Not here, measured and in the README:
    centring's damping from 10 s with these 4 robots (2026-12-25: 0.5 / 1 / 3 / 6 / 8 s
    within 0.1 / 0.04 / 0.2 / 0.02 / 2.4 %, 10 s 117 %, 12 s the gradient -7.1 against
    -6e-5, its point gradient 0.041: one of the interval's 4 points exploding) and from 6 s
    with 16 (the gradient 3.4 against 4e-4 at 6 s: a start near a wall touches it or not;
    a contact that slides along the wall instead of stopping, tried, read 2.8e4), frontal's blur
    below 1 px (0.9 px 19 %: aliased false ranges read 1.2-1.6 m from the end wall) and a
    1 m softness (24 %: its ramp starts 1.3-1.6 m away, where the range is unresolved), the
    locust's 8 robots at 1.5 cm (27 %, the loss's minimum: 2026-12-25, 0.5 / 1 / 1.5 / 2 cm
    0.7 / 0.8 / 27 / 1.0 % off, at 1.5 cm the gradient -3.9e-4 against -5.4e-4, a
    difference of 0.4 % of the sweep's largest slope, 0.034 at 0.5 cm). Frontal's blur
    below 1 px and its softness beyond 0.5 m are outside its ``bounds`` now: ``tune``
    stays inside them."""
    for p in gradcheck.sweep(tasks.get(name, randomise=True), param, values, **options):
        assert p.error < 0.05, (name, param, p)
