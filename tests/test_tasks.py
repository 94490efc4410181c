"""The paper's experiments through the task protocol. Quick runs and gradients by
default; the full experiments behind -m slow."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tasks
from diffnav import robot as rb
from diffnav.robot import params as P

ALL = tasks.list_tasks()
CLOSED = [n for n in ALL if tasks.get(n).closed_loop]
# the default run keeps a few of each (compilation dominates: 10-25 s a quick run, 20-30 s
# a gradient; frontal's virtual peering in the loop: 70 s and two minutes); the rest run
# under -m slow
FAST_QUICK_RUNS = {"centring", "moving_grating", "surface", "egomotion"}
FAST_GRADIENTS = {"centring"}


def test_registry():
    assert ALL == ["centring", "moving_grating", "obstacle", "speed", "cruise", "frontal", "clutter", "odometry", "bee_tunnel",
                   "peering", "locust", "surface", "egomotion", "path_integration"]
    assert isinstance(tasks.get("speed"), tasks.Task)
    assert tasks.get("centring", widths=(0.4, 0.8)).widths == (0.4, 0.8)
    with pytest.raises(ValueError, match="task name must be one of"):
        tasks.get("maze")


@pytest.mark.parametrize("name", ALL)
def test_protocol_is_complete(name):
    t = tasks.get(name)
    assert t.name == name and t.description and "\n" not in t.description and len(t.description) < 110
    assert t.reference and all(isinstance(r, tasks.Ref) for r in t.reference.values())
    setup, params = t.robot()
    if t.closed_loop:
        assert isinstance(setup, rb.Robot)
        setup.check_params(params)
    P.check(params)
    assert P.flatten(params)  # every task has tunable numbers
    assert set(t.tunable or ()) <= set(P.flatten(params)), t.tunable


# measured (seed 0, no collision): quick (6 robots, 30 steps) median 2.6 % of the path, 0.40 deg, 5 of 6
# within 5 % / 5 deg; full (50 robots, 40 steps) 1.94 %, 0.13 deg, 47 of 50 (target 95 %): issue 14.
def _quick(name):
    marks = [] if name in FAST_QUICK_RUNS else [pytest.mark.slow]
    return pytest.param(name, marks=marks)


def _window_misses(task, result):
    """Per robot, the steps at which a ray that the lateral windows weigh (the robot's own
    ``LateralSpeeds`` windows) hits nothing: past a wall's end."""
    import math

    import jax.numpy as jnp

    import rendering as R
    from diffnav.robot import estimators, sensors
    from diffnav.vision import ring_windows

    parts = task.robot()[0].parts
    cam = next(p for p in parts if isinstance(p, sensors.RingSensor)).camera()
    lat = next(p for p in parts if isinstance(p, estimators.LateralSpeeds))
    weights = np.asarray(ring_windows(cam.n_units, (math.pi / 2, -math.pi / 2), math.radians(lat.window_deg),
                                      shape=lat.window))
    win = (weights != 0).any(0)
    ids = jax.jit(jax.vmap(jax.vmap(lambda sc, p: R.render_depth(sc, cam, p).object_id, in_axes=(None, 0))))
    oid = np.asarray(ids(result.worlds.scenes, jnp.asarray(result.signals.pose, jnp.float32)))
    return (oid[..., win] < 0).any(-1).sum(1)


@pytest.mark.parametrize("name", ["centring", "odometry", pytest.param("cruise", marks=pytest.mark.slow),
                                  pytest.param("speed", marks=pytest.mark.slow)])
def test_lateral_windows_never_look_past_the_walls(name):
    """The corridor runs start far enough in (``tasks._corridor.START_X``) that no lateral
    window of a robot turned toward the midline sees past the walls' start. Started 0.3 m in,
    centring's six robots saw a miss in 0-5 steps each (the quick run's two: 0 and 4),
    odometry's 25 at a gain of 2.25 in up to 13 (of the six here: one, in 11), and the
    odometry gain's gradient at 1.0 was 7.2 % off over 64 robots (stop distances jumping by
    1e-4 m between gains 2.5e-3 apart)."""
    task = tasks.get(name)
    # odometry at the top of its gain's useful range (2.25), where its robots turn the most
    params = P.replace(P.as_arrays(task.robot()[1]), {"centring.gain": 2.25}) if name == "odometry" else None
    # odometry's calibration run and five trials (started 0.3 m in, the fifth saw past in 11 steps)
    r = task.run(quick=True, n=6 if name == "odometry" else None, params=params)
    misses = _window_misses(task, r)
    assert not misses.any(), misses.tolist()


@pytest.mark.parametrize("name", [_quick(n) for n in ALL])
def test_quick_run_passes_its_reference(name):
    r = tasks.get(name).run(quick=True)
    assert [c.name for c in r.checks] == list(tasks.get(name).reference)
    assert all(np.isfinite(c.measured) for c in r.checks)
    assert r.passed, r.summary()
    # its figure and the command line's top-down view draw from the result
    from diffnav.cli import plots

    fig = tasks.get(name).figure(r) or plots.metrics_figure(r)
    assert fig.axes  # Table 1 too: its text sits in an axes of its own
    plots._plt().close(fig)


def _grad(name):
    marks = [] if name in FAST_GRADIENTS else [pytest.mark.slow]
    return pytest.param(name, marks=marks)


@pytest.mark.parametrize("name", [_grad(n) for n in CLOSED])
def test_loss_gradient_through_a_short_rollout_is_finite(name):
    t = tasks.get(name)
    setup, params = t.setup(horizon=6)
    key = jax.random.PRNGKey(0)
    worlds, starts = t.batch(key, t.n_quick, setup)
    val, g = jax.jit(jax.value_and_grad(t.objective(setup, worlds, starts, key)))(P.as_arrays(params))
    assert np.isfinite(float(val))
    flat = P.flatten(g)
    assert all(np.all(np.isfinite(np.asarray(v))) for v in flat.values())
    assert any(float(np.abs(np.asarray(v)).max()) > 0 for v in flat.values())


def test_tasks_of_equal_options_are_equal_and_share_their_programs():
    """A task is a value (``jit`` takes it as a static argument): the same class and
    options are equal, with one hash; any other option, or a subclass, is another task.
    An equal task's validation loss is not traced again."""
    from diffnav import tune

    a, b = tasks.get("surface", levels=1), tasks.get("surface", levels=1)
    assert a == b and hash(a) == hash(b) and a is not b
    assert a != tasks.get("surface", levels=2) and a != tasks.get("surface", levels=1, texture_period=0.05)
    assert a != type("Sub", (type(a),), {})(levels=1) and a != "surface"
    one = dict(cases=((-60.0, 0.0),), levels=1)
    before = tune.TRACES["val"]
    first = tune.validation(tasks.get("surface", **one), robots=1)(tasks.get("surface", **one).robot()[1])
    again = tune.validation(tasks.get("surface", **one), robots=1)(tasks.get("surface", **one).robot()[1])
    assert first == again and tune.TRACES["val"] - before == 1


def test_verdict_marks_failures():
    t = tasks.get("centring")
    checks = t.verdict({"max_final_offset_over_width": 0.05, "collisions": 0})
    assert [c.passed for c in checks] == [False, True]
    assert checks[0].as_dict() == {"name": "max_final_offset_over_width", "measured": 0.05, "allowed": "<= 0.02",
                                   "pass": False}
    assert not tasks.Ref.at_most(1.0).passes(float("nan"))


def test_a_fixed_robot_count_is_refused_otherwise_before_any_world_is_built():
    t = tasks.get("bee_tunnel")
    assert t.fixed_robots and t.n_default == 13
    with pytest.raises(ValueError, match="bee_tunnel runs exactly 13 robots, got 5"):
        t.batch(jax.random.PRNGKey(0), 5, t.robot()[0])


def test_first_crossing_interpolates_and_extrapolates():
    from tasks.base import first_crossing

    o = np.array([[0.0, 1.0, 2.0, 3.0], [0.0, 0.5, 1.0, 1.5]], np.float32)
    d = np.array([[0.0, 0.1, 0.2, 0.3], [0.0, 0.1, 0.2, 0.3]], np.float32)
    out = np.asarray(first_crossing(o, d, 2.5))
    np.testing.assert_allclose(out, [0.25, 0.5], rtol=1e-6)  # the second never reaches 2.5: in proportion
    # an odometer that never moved: far, finite, and so is its gradient
    still = jnp.zeros((1, 4), jnp.float32)
    value, grad = jax.value_and_grad(lambda v: first_crossing(v, d[:1], 2.5)[0])(still)
    assert np.isfinite(float(value)) and float(value) >= 1e5 and np.all(np.isfinite(np.asarray(grad)))


@pytest.mark.slow
@pytest.mark.parametrize("name", ALL)
def test_full_experiment_passes_its_reference(name):
    r = tasks.get(name).run()
    assert r.passed, r.summary()


@pytest.mark.slow
def test_table1_distance2_more_consistent_off_centre():
    t = tasks.get("odometry")
    r = t.run()
    rows = t.table(r.signals)
    for name in ("started off-centre", "off-centre, slower"):
        assert rows[name]["distance2"]["sd_pct"] < rows[name]["distance1"]["sd_pct"]


@pytest.mark.parametrize("period", [0.01, 0.02, 0.05])
def test_surface_holds_for_three_texture_scales(period):
    """Issue 14: the plane builder's 1 cm noise and two coarser ones, slopes and tilts from
    -70 to 70 deg and the paper's two cases, within 2 deg and 2 % of the range."""
    cases = tuple((s, 0.0) for s in (-70.0, 0.0, 70.0)) + tuple((0.0, t) for t in (-70.0, 70.0)) + (
        (-60.0, 0.0), (0.0, -60.0))
    task = tasks.get("surface", cases=cases, texture_period=period)
    r = task.run(n=len(cases))
    assert r.passed, r.metrics


@pytest.mark.slow  # a minute on a clean checkout (compiling the pre-peer chain), like the peering quick run
def test_peering_fine_texture_with_pre_peers():
    """Texture of 1.8 px a period under the task's 3 cm peer: motions of 0.9 to 9 px, up to
    five periods, alias with a single peer (``task.run(n=4)``'s worlds: the 0.3 and 0.5 m
    panels 19x and 199x off; these two worlds: 2.3 %, hence no comparison here); the default setup samples the peer at a ninth and a third of it first, each
    interpolation started from the last motion, and holds every distance by peering and
    virtual peering (measured, three seeds' 4 worlds: worst median error 1.2-2.4 %)."""
    import jax
    import numpy as np

    from tasks.peering import PeeringRangefinder

    task = tasks.get("peering", periods=(1.8, 1.8))
    setup, params = task.robot()
    assert setup == PeeringRangefinder() and setup.prepeers == 2
    key = jax.random.PRNGKey(0)
    w, s = task.batch(key, 2, setup)
    sig = task.simulate(setup, params, w, s, key)
    assert float(np.max(np.asarray(task.errors(sig)))) < 0.03
    assert float(np.max(np.asarray(task.errors(sig, sig.virtual_depth)))) < 0.03
    for bad in (0.5, -2.0, True):
        with pytest.raises(ValueError, match="prepeer must be 0"):
            PeeringRangefinder(prepeer=bad)
    for bad in (0, 9, 1.5):
        with pytest.raises(ValueError, match="prepeers must be an integer"):
            PeeringRangefinder(prepeers=bad)


@pytest.mark.slow  # 23 s: four forward-mode programs through the soft-edged ray caster
def test_egomotion_views_derivative_by_the_separation_is_one_tangent_scaled():
    """``tasks.egomotion._views``' rule (one tangent of the separation through the ray
    caster, scaled per lane) against the plain derivative of the same renders: by the
    separation in three batched lanes, as tuning's forward mode runs it, and by the poses
    (the plain rule)."""
    import jax.numpy as jnp

    import rendering as R
    from tasks import egomotion as E

    setup = E.RingPairRig(n_units=48)
    scene = R.worlds.corridor(2.0, 0.5, left=R.textures.noise(0.05, seed=1), right=R.textures.noise(0.05, seed=2),
                              capacity=R.Capacity(walls=2, boxes=0, cylinders=0, planes=1, spheres=0, quads=0,
                                                  textures=3))
    poses = jnp.asarray([[0.6, 0.05, 0.3], [0.63, 0.07, 0.35]], jnp.float32)
    sep = jnp.float32(0.04)
    lanes = jnp.asarray([1.0, 0.0, -2.5], jnp.float32)
    plain = lambda s, p: E._render_views(setup, scene, s, p)  # noqa: E731
    ours = lambda s, p: E._views(setup, scene, s, p)  # noqa: E731
    f = jax.jit(lambda fn: jax.vmap(lambda t: jax.jvp(lambda s: fn(s, poses), (sep,), (t,)), out_axes=(None, 0))(lanes),
                static_argnums=0)
    (v0, d0), (v1, d1) = f(plain), f(ours)
    np.testing.assert_allclose(v1, v0, atol=1e-6)
    np.testing.assert_allclose(d1, d0, rtol=1e-4, atol=1e-4 * float(jnp.max(jnp.abs(d0))))
    assert float(jnp.max(jnp.abs(d0[0]))) > 0 and float(jnp.max(jnp.abs(d1[1]))) == 0
    dp = jnp.ones_like(poses) * jnp.asarray([[0.01, -0.02, 0.05]])
    _, e0 = jax.jvp(lambda p: plain(sep, p), (poses,), (dp,))
    _, e1 = jax.jvp(lambda p: ours(sep, p), (poses,), (dp,))
    np.testing.assert_allclose(e1, e0, rtol=1e-4, atol=1e-4 * float(jnp.max(jnp.abs(e0))))


def test_obstacle_soft_edges_variant_is_its_own_task():
    """``Obstacle(soft_edges=True)``: a soft-edged ring and the map's derivative kept; the
    default keeps hard edges and a detached map; the same worlds. Another option: another
    task (its own programs)."""
    from diffnav.robot import clutter

    for soft in (False, True):
        t = tasks.get("obstacle", soft_edges=soft)
        robot, _ = t.robot()
        ring = next(q for q in robot.parts if isinstance(q, rb.RingSensor))
        gmap = next(q for q in robot.parts if isinstance(q, clutter.ObstacleMap))
        assert ring.soft_edges is soft and gmap.detach is not soft
        walls = np.asarray(t.worlds(jax.random.PRNGKey(0), 2).scenes.walls.mask).sum(-1)
        assert walls.tolist() == [2, 2]
    assert tasks.get("obstacle", soft_edges=True) != tasks.get("obstacle")
    with pytest.raises(ValueError, match="soft_edges must be True or False"):
        tasks.get("obstacle", soft_edges=1)


def test_moving_grating_loss_is_finite_for_a_stopped_or_slow_robot():
    """A robot stopped at a wall (settled speed 0) or slower than a grating moving with it
    (``1 - g / v`` below 0) has a finite error and loss, with a finite gradient; the
    others' errors are the law's (measured in random-parameter batches: ``g / 0`` made the
    loss NaN in 46 of 50)."""
    from diffnav.robot import Bundle

    t = tasks.get("moving_grating")
    T = t.settle
    speed = np.array([0.12, 0.0, 0.02, 0.12], np.float32)[:, None] * np.ones((1, T), np.float32)
    pose = np.zeros((4, T, 3), np.float32)
    pose[:, :, 1] = np.array([0.0, -0.2, 0.25, 0.05], np.float32)[:, None]
    world = Bundle(g=jnp.asarray([0.06, 0.06, 0.06, -0.06]), width=jnp.full(4, 0.6))

    def loss(v):
        return t.loss(Bundle(pose=jnp.asarray(pose), speed=v, world=world))

    value, grad = jax.value_and_grad(loss)(jnp.asarray(speed))
    err = np.asarray(t._errors(Bundle(pose=jnp.asarray(pose), speed=jnp.asarray(speed), world=world)))
    assert np.isfinite(float(value)) and np.all(np.isfinite(np.asarray(grad))) and np.all(np.isfinite(err))
    # the robots the law holds for: (0.3 - y) / (0.3 + y) against 1 - g / v
    np.testing.assert_allclose(err[[0, 3]], [(1.0 - 0.5) / 0.5, ((0.25 / 0.35) - 1.5) / 1.5], rtol=1e-5)


def test_locust_range_leaves_out_the_box_silhouette():
    """The locust test reads each world's box range as the mean over the patches whose
    3 x 3 neighbourhood sees the box's face (no patch straddling its silhouette, whose
    motion switched between the box's and the wall's), and over the face's patches where
    no such neighbourhood exists (a far box): the readings finite either way."""
    import rendering as R
    from tasks.peering import patch_centers

    for box, wall, interior in ((0.5, 1.0, True), (1.5, 3.0, False)):
        task = tasks.get("locust", box=box, wall=wall, box_spread=0.0)
        setup, default = task.setup(quick=True)
        w, s = task.batch(jax.random.PRNGKey(0), 2, setup)
        sig = task.simulate(setup, P.as_arrays(default), w, s, None)
        on = np.asarray(sig.on_box)
        assert np.isfinite(np.asarray(task.factors(sig))).all() and np.isfinite(float(task.loss(sig)))
        sel = np.asarray(sig.on_box)  # the factor: the chosen patches' mean, moving over still
        means = [np.asarray(d)[k][sel[k]].mean() for k in range(2) for d in (sig.moving, sig.still)]
        np.testing.assert_allclose(np.asarray(task.factors(sig)), [means[0] / means[1], means[2] / means[3]],
                                   rtol=1e-5)
        # the face, independently: patch centres whose ray meets the box's face plane
        depth = np.asarray(R.render_depth(jax.tree_util.tree_map(lambda a: a[0], w.scenes),
                                          setup.camera(), jnp.zeros(3)).depth)
        cx, cy = patch_centers(setup.height, setup.width, setup.patch)
        ix, iy = np.round(cx).astype(int), np.round(cy).astype(int)
        x, y = ix - (setup.width - 1) / 2, iy - (setup.height - 1) / 2
        z = depth[iy][:, ix] * setup.focal / np.sqrt(x[None] ** 2 + y[:, None] ** 2 + setup.focal ** 2)
        face = np.abs(z - box) < 0.02 * box
        assert face.any() and not (on[0] & ~face).any()
        if interior:  # every chosen patch's eight neighbours see the face: none at the silhouette
            pad = np.pad(face, 1)
            nb = sum(pad[i:i + face.shape[0], j:j + face.shape[1]].astype(int) for i in range(3) for j in range(3))
            assert on[0].sum() >= 8 and (nb[on[0]] == 9).all() and (on[0] == (nb == 9)).all()
        else:  # a far box: no such neighbourhood, the face's patches
            assert (on[0] == face).all()


def test_batch_is_draw_then_check():
    """``batch`` = ``draw`` (worlds and starts) then ``check_batch`` (each start checked):
    ``tune`` traces its step on a drawn batch and checks it while the step compiles."""
    task = tasks.get("centring", randomise=True)
    setup, _ = task.setup(quick=True)
    key = jax.random.PRNGKey(3)
    w, s = task.batch(key, 3, setup)
    w2, s2 = task.draw(key, 3, setup)
    np.testing.assert_array_equal(s, s2)
    np.testing.assert_array_equal(np.asarray(w.scenes.walls.p0), np.asarray(w2.scenes.walls.p0))
    task.check_batch(w2, s2, setup)
    bad = s2.copy()
    bad[1, 1] = 5.0  # beyond the corridor's wall
    with pytest.raises(ValueError, match="start pose"):
        task.check_batch(w2, bad, setup)


_COMPILES = []
jax.monitoring.register_event_duration_secs_listener(
    lambda name, _, **kw: _COMPILES.append(name) if name == "/jax/core/compile/backend_compile_duration" else None)


@pytest.mark.parametrize("name", [n for n in tasks.list_tasks() if not tasks.get(n).fixed_robots])
def test_a_batch_of_new_size_compiles_nothing(name):
    """Worlds and their info are built and stacked on the host and the starts checked by
    compiled programs (once a capacity): a batch of another size compiles nothing. Op by
    op, every new array shape compiled a conversion the first time (40 ms each; a corridor
    task's first batch took 2.6 s, path integration's 3.1 s; 1.0 and 0.5 s since
    2026-12-25, the same worlds and starts to the bit)."""
    task = tasks.get(name)
    setup, _ = task.setup(quick=True)
    task.batch(jax.random.PRNGKey(0), 2, setup)
    n0 = len(_COMPILES)
    w, s = task.batch(jax.random.PRNGKey(1), 3, setup)
    assert len(_COMPILES) == n0, _COMPILES[n0:]
    assert s.shape == (3, 3) and jax.tree_util.tree_leaves(w.scenes)[0].shape[0] == 3
