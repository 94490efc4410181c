"""The clutter robot's parts (Section 4, Fig. 6): the obstacle map from image motion, the
smooth direction choice, collisions reported; the full task under -m slow (test_tasks)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rendering as R
import diffnav as dn
import tasks
from diffnav import robot as rb
from diffnav.robot import clutter
from diffnav.robot import params as P
from tasks.base import Worlds


def _field(cylinders):
    b = R.SceneBuilder(R.Capacity.only(cylinders=len(cylinders), planes=1, textures=len(cylinders) + 1))
    for i, (x, y, r) in enumerate(cylinders):
        b.add_cylinder((x, y), r, z=(0.0, 0.5), texture=R.textures.noise(0.03, seed=i + 3))
    b.add_plane(0.0, texture=R.worlds.DEFAULT_FLOOR)
    return b.build()


@pytest.fixture(scope="module", params=["i2a", "gradient"])
def passing(request):
    """A robot driving straight past two cylinders, its final map (each image-motion method)."""
    scene = _field([(1.0, 0.35, 0.1), (1.4, -0.5, 0.08)])
    robot = rb.Robot((rb.RingSensor(n_units=360, acceptance=2.0), clutter.Segments(),
                      clutter.ObstacleMap(method=request.param),
                      rb.CruiseSpeed(), rb.ConstantTurn()), horizon=80)
    p = P.replace(robot.default_params(), {"cruise.speed": 0.15})
    final, sig = jax.jit(rb.rollout)(robot, p, scene, jax.random.PRNGKey(0), jnp.zeros(3))
    return scene, final.parts["map"], sig, request.param


def test_map_points_lie_on_the_obstacles(passing):
    scene, m, sig, method = passing
    assert not bool(sig.collided[-1]) and int(sig.segment[-1]) == 5  # 1.2 m in 0.2 m segments
    conf = np.asarray(m.confidence)
    assert np.all((conf >= 0) & (conf < 1)) and np.all(np.isfinite(np.asarray(m.points)))
    good = conf > 0.3
    assert good.sum() >= 10
    gap = np.abs(np.asarray(jax.vmap(rb.clearance, (None, 0))(scene, m.points)))[good]
    # measured (the relative texture gate, 3e-3): I2A median 3.7 cm, 90 % within 11.3 cm of a
    # surface (3.0 and 8.3 with the absolute gate before); the gradient scheme 4.5 and 12.6 cm (motions of a few units a step, beyond its accurate range)
    i2a = method == "i2a"
    assert np.median(gap) < (0.045 if i2a else 0.07) and np.percentile(gap, 90) < (0.12 if i2a else 0.16)
    # both cylinders are in the map
    for c in ((1.0, 0.35), (1.4, -0.5)):
        near = np.hypot(*(np.asarray(m.points)[good] - np.array(c)).T) < 0.2
        assert near.any()


def _map_segment(amp, *, n=360, steps=4):
    """One segment of ``ObstacleMap`` driving straight at 0.12 m/s: a strong texture
    moving as a wall 0.5 m abeam on the left would (sector 9), and a faint texture of
    amplitude ``amp`` in the rear sector 17 (10 deg off the axis, next to no baseline),
    fresh at every step (no coherent motion). Returns the sectors' ranges and the new
    points' confidences."""
    m = clutter.ObstacleMap()
    p = P.as_arrays(m.default_params())
    rng = np.random.default_rng(0)
    az = 2 * np.pi * np.arange(n) / n
    strong = dn.blur_ring(jnp.asarray(rng.random(n), jnp.float32), 2.0)
    win = np.exp(-0.5 * (np.angle(np.exp(1j * (az - np.pi / 2))) / 0.3) ** 2)
    fwin = np.exp(-0.5 * (np.angle(np.exp(1j * (az - 2 * np.pi * 17 / 36))) / 0.08) ** 2)
    noise = [dn.blur_ring(jnp.asarray(rng.random(n), jnp.float32), 2.0) - 0.5 for _ in range(steps + 1)]
    unit = 2 * np.pi / n

    def ring(k):
        return 0.5 + win * (dn.shift_ring(strong, k * 0.012 / 0.5 / unit) - 0.5) + amp * fwin * noise[k]

    bus = dict(ring=ring(0), pose=jnp.zeros(3), speed=jnp.float32(0.12), turn=jnp.float32(0.0), dt=0.1,
               new_segment=jnp.zeros((), bool))
    st, out = m.init(p, bus)
    for k in range(1, steps + 1):
        st, out = m.step(p, st, dict(bus, ring=ring(k), new_segment=jnp.asarray(k == steps)))
    return out["sector_range"], st.confidence[:36]


@jax.jit
def _map_segment_jvp(amp):
    return jax.jvp(_map_segment, (amp,), (jnp.float32(1.0),))  # one program for every amplitude


@pytest.mark.parametrize("amp", [1e-3, 3e-3, 1e-2])
def test_an_ill_posed_sector_reads_far_with_a_bounded_derivative(amp):
    """A faint incoherent texture where there is next to no baseline reads no obstacle
    (the far limit, 3 m, no confidence, no derivative), while the wall abeam reads its
    0.5 m. Without the map's priors (``prior_baseline``, the image motion's energy floor)
    the rear sector read 0.75 / 1.6 / 2.5 m changing at 1.6e4 / 2.3e4 / 1.7e4 m per unit
    of the texture's amplitude."""
    (r, c), (dr, dc) = _map_segment_jvp(jnp.float32(amp))
    assert float(r[17]) > 2.9 and abs(float(dr[17])) < 1.0 and float(c[17]) < 1e-6 and abs(float(dc[17])) < 1e-4
    assert abs(float(r[9]) - 0.5) < 0.03 and float(c[9]) > 0.4


def test_direction_scores_and_soft_heading():
    # a wall of confident points across the way ahead, 0.5 m away
    pts = jnp.stack([jnp.full(9, 0.5), jnp.linspace(-0.2, 0.2, 9)], -1)
    conf = jnp.ones(9)
    dirs = jnp.array([0.0, math.pi / 2, math.pi])
    d = np.asarray(clutter.direction_scores(jnp.zeros(2), dirs, pts, conf, margin=0.1, lookahead=0.8))
    assert d[0] > 0.95 and d[1] < 0.01 and d[2] < 1e-3
    # out of range: nothing counts
    far = np.asarray(clutter.direction_scores(jnp.zeros(2), dirs, pts, conf, margin=0.1, lookahead=0.3))
    assert far[0] < 0.01
    all_dirs = jnp.asarray(2 * np.pi * np.arange(36) / 36, jnp.float32)

    def heading(t, margin=0.1):
        danger = clutter.direction_scores(jnp.zeros(2), all_dirs, pts, conf, margin=margin, lookahead=0.8)
        return clutter.soft_heading(all_dirs, (1 - jnp.cos(all_dirs)) + 4.0 * danger, t)

    h = float(heading(0.05))
    # the nearest direction to the goal (ahead) whose corridor clears the wall's end
    assert 0.45 < abs(h) < 1.2
    # the choice is smooth: its gradient with respect to the temperature and the margin
    # agrees with central differences over a sweep (the symmetric case is tilted)
    def tilted(t, margin):
        danger = clutter.direction_scores(jnp.zeros(2), all_dirs, pts + jnp.array([[0.0, 0.05]]), conf, margin=margin,
                                          lookahead=0.8)
        return clutter.soft_heading(all_dirs, (1 - jnp.cos(all_dirs)) + 4.0 * danger, t)

    for t in (0.03, 0.05, 0.1, 0.3, 1.0):
        for m in (0.05, 0.1, 0.15):
            g = jax.grad(tilted, argnums=(0, 1))(jnp.float32(t), jnp.float32(m))
            for i, (x, step) in enumerate(((t, 0.01 * t), (m, 0.01 * m))):
                args = [t, m]
                args[i] = x + step
                hi = float(tilted(*map(jnp.float32, args)))
                args[i] = x - step
                lo = float(tilted(*map(jnp.float32, args)))
                fd = (hi - lo) / (2 * step)
                assert abs(float(g[i]) - fd) <= 0.05 * abs(fd) + 0.02, (t, m, i, float(g[i]), fd)


def _task_batch(task, cylinders_per_world, goals):
    scenes = R.stack([_field(c) for c in cylinders_per_world])
    f = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    info = rb.Bundle(goal_x=f([g[0] for g in goals]), goal_y=f([g[1] for g in goals]),
                     obstacles=f([len(c) for c in cylinders_per_world]))
    return Worlds(scenes, info), np.zeros((len(goals), 3), np.float32)


def test_collisions_are_reported_and_the_goal_reached():
    t = tasks.get("clutter")
    setup, p = t.setup(horizon=220)
    # one world with a cylinder on the straight line, one with it aside; a robot blind to
    # its map (danger 0) hits the first and reaches the goal of the second
    worlds, starts = _task_batch(t, [[(1.2, 0.0, 0.1)], [(1.2, 0.8, 0.1)]], [(2.5, 0.0), (2.5, 0.0)])
    blind = P.replace(P.as_arrays(p), {"seek.danger": 0.0, "seek.zigzag": 0.0})
    sig = t.simulate(setup, blind, worlds, starts, jax.random.PRNGKey(0))
    assert np.asarray(sig.collided[:, -1]).tolist() == [True, False]
    m = t.metrics(sig)
    assert float(m["collision_rate"]) == 0.5 and float(m["success_rate"]) == 0.5
    # with its map it goes round the cylinder
    sig = t.simulate(setup, P.as_arrays(p), worlds, starts, jax.random.PRNGKey(0))
    assert not np.asarray(sig.collided[:, -1]).any()
    assert float(t.metrics(sig)["success_rate"]) == 1.0
    clear = np.asarray(sig.clearance[0])
    assert clear.min() > 0.02


def test_bad_parts_and_parameters_are_refused():
    t = tasks.get("clutter")
    _, p = t.setup(horizon=40)
    with pytest.raises(ValueError, match="ObstacleMap.capacity"):
        clutter.ObstacleMap(n_sectors=36, capacity=10)
    with pytest.raises(ValueError, match="Segments.length"):
        clutter.Segments(length=0.0)
    with pytest.raises(ValueError, match=r"params.seek.temperature must be"):
        t.run(n=1, params=P.replace(P.as_arrays(p), {"seek.temperature": 0.0}))


@pytest.mark.slow  # 23 s of compiling: the default run's budget
def test_loss_gradient_is_finite():
    t = tasks.get("clutter")
    setup, p = t.setup(horizon=40)
    worlds, starts = _task_batch(t, [[(0.8, 0.1, 0.1)], [(0.9, -0.3, 0.08)]], [(2.0, 0.2), (2.0, -0.2)])
    f = t.objective(setup, worlds, starts, jax.random.PRNGKey(0))
    val, g = jax.jit(jax.value_and_grad(f))(P.as_arrays(p))
    assert np.isfinite(float(val))
    flat = P.flatten(g)
    assert all(np.all(np.isfinite(np.asarray(v))) for v in flat.values())
    assert abs(float(flat["seek.speed"])) > 0  # faster: nearer the goal sooner


@pytest.mark.slow
def test_tuning_the_direction_choice_helps_on_held_out_fields():
    """From a cautious start (margin 0.16 m, zig-zag 0.7 rad), 30 iterations of
    ``diffnav.tune`` over the direction choice's parameters (the best of six validations
    kept); measured on 48 held-out fields (seed 7), the tests' XLA level 0: success
    92 -> 100 %, path 1.25 -> 1.08 times the straight line (validation loss 0.301 -> 0.242;
    at XLA's default level 90 -> 98 %, 1.27 -> 1.09). The clutter rollout is chaotic in
    float32: a change of the program's rounding (forward-mode gradients, 0255543) moved the
    validation loss after 5 and 10 iterations from under the start's to 0.57 and 0.76
    (a field's robot colliding), so ten iterations, as this test had, pass or fail by the
    rounding; over 30 the validations read 0.57, 0.76, 0.51, 0.72, 0.243, 0.242."""
    from diffnav.tune import tune

    t = tasks.get("clutter")
    _, p0 = t.setup()
    start = P.replace(P.as_arrays(p0), {"seek.margin": 0.16, "seek.zigzag": 0.7})
    res = tune(t, names=t.tunable, params=start, iterations=30, robots=8, val_robots=32, learning_rate=0.05, seed=0,
               val_every=5, progress=False, quick=False)
    assert res.best_val_loss < res.start_val_loss
    before, after = (t.run(n=48, seed=7, params=p).metrics for p in (start, res.params))
    assert after["success_rate"] >= before["success_rate"]
    assert after["mean_path_ratio"] < before["mean_path_ratio"] - 0.05
