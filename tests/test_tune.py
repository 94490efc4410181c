"""Gradient tuning: unconstrained coordinates, one compilation, checkpoints and resume."""

import os

import hypothesis.strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings

import tasks
from diffnav import tune as T
from diffnav.robot.params import Range

RANGES = [Range(0.0, 20.0), Range(0.0, 2.0, low_open=True), Range(-10.0, 10.0), Range(0.1, None), Range(None, None)]


@settings(max_examples=60, deadline=None)
@given(i=st.integers(0, len(RANGES) - 1), z=st.floats(-30, 30))
def test_unconstrained_coordinates_stay_inside_the_range(i, z):
    r = RANGES[i]
    x = float(T.from_unconstrained(jnp.float32(z), r))
    assert np.isfinite(x) and r.contains(np.asarray(x)) and (not r.low_open or x > r.low)
    if abs(z) < 8:  # round trip away from the saturated ends
        assert float(T.to_unconstrained(x, r)) == pytest.approx(z, abs=1e-3 * (1 + abs(z)))


SURFACE = dict(cases=((-60.0, 0.0), (25.0, 15.0)), levels=1)  # one level: compiles faster


def _surface():
    # a cheap open-loop task: tune the peering baseline of the surface experiment
    return tasks.get("surface", **SURFACE)


@pytest.mark.parametrize("gradient", ["auto", T.Smoothed(sigma=0.1, pairs=2)], ids=["pathwise", "smoothed"])
def test_tune_compiles_once_and_checkpoints_resume_bit_for_bit(tmp_path, gradient):
    task = _surface()
    kw = dict(names=("peering.baseline",), learning_rate=0.3, robots=2, val_robots=2, seed=3, progress=False,
              gradient=gradient)
    start = tasks.get("surface").robot()[1]
    before = dict(T.TRACES)  # other tests in this process traced other steps
    full = T.tune(task, iterations=4, checkpoint=str(tmp_path / "a"), every=2, **kw)
    # four iterations, one traced step and at most one traced validation (none if a test
    # before in this process traced it for an equal task)
    traced = {k: T.TRACES[k] - before.get(k, 0) for k in ("step", "val")}
    assert traced["step"] == 1 and traced["val"] <= 1, traced
    assert len(full.history["loss"]) == 4 and all(np.isfinite(full.history["grad_norm"]))
    assert full.best_val_loss <= full.start_val_loss
    assert float(full.params.peering.baseline) != float(start.peering.baseline)
    # interrupted after 2 iterations, then resumed to 4
    half = T.tune(task, iterations=2, checkpoint=str(tmp_path / "b"), every=2, **kw)
    assert half.iterations == 2
    resumed = T.tune(task, iterations=4, checkpoint=str(tmp_path / "b"), every=2, resume=True, **kw)
    timing = lambda h: {k: v for k, v in h.items() if k != "seconds"}  # noqa: E731
    assert timing(resumed.history) == timing(full.history)
    assert float(resumed.params.peering.baseline) == float(full.params.peering.baseline)
    # the bounds are part of the run: narrowed otherwise, the checkpoint belongs to another
    with pytest.raises(ValueError, match="belongs to another run"):
        T.tune(task, iterations=4, checkpoint=str(tmp_path / "b"), every=2, resume=True,
               bounds={"peering.baseline": (0.003, 0.006)}, **kw)


def test_bench_step_times_the_program_tune_compiles():
    from diffnav.bench.step import measure

    before = dict(T.TRACES)
    # the step and validation programs of the tuning tests beside it (one compilation each
    # through the persistent cache; the validation's trace is reused if a test before in
    # this process traced it for an equal task)
    row = measure(_surface(), names=("peering.baseline",), robots=2, learning_rate=0.3, rounds=1, min_time=0.01)
    traced = {k: T.TRACES[k] - before.get(k, 0) for k in ("step", "val")}
    assert traced["step"] == 1 and traced["val"] <= 1, traced
    assert row["parameters"] == ["peering.baseline"] and row["gradient"] == "forward" and row["robots"] == 2
    assert min(row["trace_s"], row["compile_s"], row["forward_compile_s"], row["step_s"], row["forward_s"]) > 0


def test_validation_is_the_loss_tuning_validates_on_and_val_every():
    task = _surface()
    with pytest.warns(T.FixedWorldsWarning, match="surface: the validation worlds are the training worlds"):
        res = T.tune(task, names=("peering.baseline",), learning_rate=0.3, robots=2, val_robots=2, iterations=3,
                     val_every=2, seed=4, progress=False)
    val = T.validation(task, robots=2, seed=4)
    # the same worlds and loss; the parameters round-trip through tuning's logit coordinates
    # (float32), and the two programs are compiled apart: equal to 1e-5 relative here
    assert val(task.robot()[1]) == pytest.approx(res.start_val_loss, rel=1e-4)
    assert val(res.params) == pytest.approx(res.best_val_loss, rel=1e-4)
    v = res.history["val_loss"]
    assert np.isnan(v[0]) and np.isfinite(v[1]) and np.isfinite(v[2])  # every 2nd and the last
    with pytest.raises(ValueError, match="val_every must be an integer >= 1"):
        T.tune(task, val_every=0, iterations=1, progress=False)


def test_randomised_egomotion_rooms_and_steps():
    task = tasks.get("egomotion", randomise=True)
    setup, _ = task.robot()
    a, sa = task.batch(jax.random.PRNGKey(1), 3, setup)
    b, sb = task.batch(jax.random.PRNGKey(2), 3, setup)
    assert not np.allclose(np.asarray(a.info.distance), np.asarray(b.info.distance)) and not np.allclose(sa, sb)
    d, r = np.asarray(a.info.distance), np.degrees(np.asarray(a.info.rotation))
    assert np.all((d >= 0.02) & (d <= 0.04)) and np.all(np.abs(r) <= 10)
    assert np.all(np.hypot(sa[:, 0], sa[:, 1]) <= 0.3)


@pytest.mark.slow  # 52 s warm: its interrupted task is a new static, compiled again (CI time)
def test_ctrl_c_leaves_a_checkpoint_that_resumes(tmp_path):
    surface = type(_surface())
    kw = dict(names=("peering.baseline",), learning_rate=0.3, robots=2, val_robots=2, seed=3, progress=False, every=100)
    full = T.tune(_surface(), iterations=4, **kw)

    class Interrupted(surface):
        calls = 0

        def batch(self, key, n, setup):  # call 1: the validation worlds; 2, 3, 4: iterations 1-3
            Interrupted.calls += 1
            if Interrupted.calls == 4:
                raise KeyboardInterrupt
            return super().batch(key, n, setup)

    d = str(tmp_path / "ctrl-c")
    with pytest.raises(KeyboardInterrupt):
        T.tune(Interrupted(**SURFACE), iterations=4, checkpoint=d, **kw)
    resumed = T.tune(_surface(), iterations=4, checkpoint=d, resume=True, **kw)
    timing = lambda h: {k: v for k, v in h.items() if k != "seconds"}  # noqa: E731
    assert timing(resumed.history) == timing(full.history)


def test_outlier_steps_are_rescaled():
    """``outlier=0``: every step after the first two exceeds 0 x the median norm, so its
    gradient is scaled to zero norm (Adam's momentum still moves the parameters)."""
    task = _surface()
    res = T.tune(task, names=("peering.baseline",), learning_rate=0.3, robots=2, val_robots=2, iterations=4,
                 outlier=0.0, progress=False)
    assert res.history["rescaled"] == [False, False, True, True]
    assert res.history["skipped"] == [False] * 4 and all(np.isfinite(res.history["val_loss"]))


def test_corrupt_or_mismatched_checkpoints_are_refused_and_kept(tmp_path):
    task = _surface()
    kw = dict(names=("peering.baseline",), robots=2, val_robots=2, progress=False, iterations=1)
    d = tmp_path / "c"
    d.mkdir()
    (d / "checkpoint.pkl").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="cannot be read"):
        T.tune(task, checkpoint=str(d), resume=True, **kw)
    assert (d / "checkpoint.pkl").read_bytes() == b"not a checkpoint"
    T.tune(task, checkpoint=str(tmp_path / "e"), seed=1, **kw)
    before = os.path.getmtime(tmp_path / "e" / "checkpoint.pkl")
    with pytest.raises(ValueError, match="belongs to another run"):
        T.tune(task, checkpoint=str(tmp_path / "e"), seed=2, resume=True, **kw)
    # the same task name with other options (two pyramid levels): another run, refused
    # before anything compiles
    other = tasks.get("surface", **{**SURFACE, "levels": 2})
    with pytest.raises(ValueError, match="task or its options"):
        T.tune(other, checkpoint=str(tmp_path / "e"), seed=1, resume=True, **kw)
    # a new run into a folder that holds one: refused, not written over
    with pytest.raises(ValueError, match="already holds a tuning run; resume=True continues it"):
        T.tune(task, checkpoint=str(tmp_path / "e"), seed=1, **kw)
    assert os.path.getmtime(tmp_path / "e" / "checkpoint.pkl") == before


def test_bad_arguments():
    task = _surface()
    with pytest.raises(ValueError, match="unknown parameter 'peering.basline'"):
        T.tune(task, names=("peering.basline",), iterations=1, progress=False)
    with pytest.raises(ValueError, match="learning_rate must be"):
        T.tune(task, learning_rate=-1.0, iterations=1, progress=False)
    with pytest.raises(ValueError, match="task must be a tasks.Task"):
        T.tune("surface", iterations=1)
    with pytest.raises(ValueError, match="resume=True needs checkpoint"):
        T.tune(task, resume=True, iterations=1, progress=False)
    with pytest.raises(ValueError, match="gradient must be one of auto, forward, reverse or a tune.Smoothed"):
        T.tune(task, gradient="smooth", iterations=1, progress=False)
    with pytest.raises(ValueError, match="Smoothed.pairs must be an integer >= 1"):
        T.tune(task, gradient=T.Smoothed(pairs=0), iterations=1, progress=False)


def test_a_failing_first_start_raises_while_the_step_compiles(monkeypatch):
    """``tune`` compiles its step in the background while it checks the first batch's
    starts: a start that fails raises at once, not after the compile."""
    import threading

    class BadStarts(type(tasks.get("centring"))):
        def starts(self, key, n, worlds):  # beyond the corridor's left wall
            return np.tile(np.array([[0.3, 5.0, 0.0]], np.float32), (n, 1))

    gate, compiled = threading.Event(), threading.Event()
    compile_ = jax.stages.Lowered.compile

    def held(self, *a, **k):  # the step's compile waits for the gate
        gate.wait(120)
        out = compile_(self, *a, **k)
        compiled.set()
        return out

    monkeypatch.setattr(jax.stages.Lowered, "compile", held)
    try:
        with pytest.raises(ValueError, match="start pose"):
            T.tune(BadStarts(), names=("centring.gain",), iterations=1, robots=2, horizon=4, progress=False)
        assert not compiled.is_set()
    finally:
        gate.set()


def test_jax_key_folding_is_deterministic():
    a = jax.random.fold_in(jax.random.PRNGKey(3), 5)
    assert np.array_equal(np.asarray(a), np.asarray(jax.random.fold_in(jax.random.PRNGKey(3), 5)))


@pytest.mark.parametrize("gradient", ["auto", pytest.param(T.Smoothed(sigma=0.05, pairs=1), marks=pytest.mark.slow)],
                         ids=["pathwise", "smoothed"])  # smoothed: about 10 s more, slow (notebook 9 runs it too)
def test_tuning_the_centring_gain_from_a_poor_start_lowers_the_validation_loss(gradient):
    task = tasks.get("centring")
    _, p = task.robot()
    poor = p.replace(centring=p.centring.replace(gain=0.2))  # a tenth of the default
    res = T.tune(task, names=("centring.gain",), params=poor, learning_rate=0.5, iterations=8, robots=4,
                 val_robots=4, horizon=60, progress=False, gradient=gradient)
    # measured: gain 0.2 -> 3.77, validation loss 0.0354 -> 0.0173, no step skipped (pathwise);
    # smoothed (one number: the central difference at +-5 % of the gain)
    assert float(res.params.centring.gain) > 1.0
    assert res.best_val_loss < 0.6 * res.start_val_loss
    assert all(np.isfinite(res.history["loss"]))


def _two_batches(name, n, **options):
    """Two batches of ``n`` robots of ``tasks.get(name, randomise=True, **options)``, by
    keys 1 and 2, and the robot they were checked against."""
    task = tasks.get(name, randomise=True, **options)
    setup, _ = task.robot()
    a, sa = task.batch(jax.random.PRNGKey(1), n, setup)
    b, sb = task.batch(jax.random.PRNGKey(2), n, setup)
    return (a, sa), (b, sb), setup


def test_randomised_obstacle_worlds_and_starts():
    """The obstacle task's ``randomise``: worlds (side, depth, the box's place, textures)
    and starts drawn from the key, each within its spread; the fixed experiment unchanged
    (four worlds, the box at 2.5 m, one start); a bad spread refused by name."""
    (a, sa), (b, sb), setup = _two_batches("obstacle", 6)
    xa = np.asarray(a.info.obstacle_x)
    assert not np.allclose(xa, np.asarray(b.info.obstacle_x)) and not np.allclose(sa, sb)
    assert np.all(np.abs(xa - 2.5) <= 0.3) and np.all(np.abs(sa[:, 1]) <= 0.05) and np.all(np.abs(sa[:, 2]) <= 0.1)
    assert set(np.round(np.asarray(a.info.depth, np.float64), 3).tolist()) <= {0.2, 0.3}
    fixed = tasks.get("obstacle")
    f, sf = fixed.batch(jax.random.PRNGKey(1), 4, setup)
    assert np.all(np.asarray(f.info.obstacle_x) == 2.5) and np.all(sf == np.array([0.3, 0.0, 0.0], np.float32))
    assert np.asarray(f.info.side).tolist() == [1.0, -1.0, 1.0, -1.0]
    with pytest.raises(ValueError, match="offset_spread must be a number in"):
        tasks.get("obstacle", randomise=True, offset_spread=0.5)
    with pytest.raises(ValueError, match=r"x_spread must be a number in \[0, 1\]"):  # the box's end out of reach
        tasks.get("obstacle", randomise=True, x_spread=1.2)
    with pytest.raises(ValueError, match="randomise must be True or False"):
        tasks.get("obstacle", randomise=1)


def test_randomised_speed_corridors_and_starts():
    """The speed task's ``randomise``: tapers (each end within its spread), textures and
    starts drawn from the key; the fixed experiment unchanged; a bad spread refused."""
    (a, sa), (b, sb), setup = _two_batches("speed", 6)
    w0, w1 = np.asarray(a.info.width_start), np.asarray(a.info.width_end)
    assert not np.allclose(w0, np.asarray(b.info.width_start)) and not np.allclose(sa, sb)
    assert np.all(np.abs(w0 - 0.8) <= 0.1 + 1e-6) and np.all(np.abs(w1 - 0.3) <= 0.1 + 1e-6)
    assert np.all(np.abs(sa[:, 1]) <= 0.05) and np.all(np.abs(sa[:, 2]) <= 0.1) and np.all(sa[:, 0] == 1.0)
    f, sf = tasks.get("speed").batch(jax.random.PRNGKey(1), 2, setup)
    assert np.all(np.asarray(f.info.width_start) == 0.8) and np.all(np.asarray(sf) == np.array([1.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match=r"width_spread must be a number in \[0, 0.1\]"):  # 0.2 m at the narrowest
        tasks.get("speed", randomise=True, width_spread=0.15)
    with pytest.raises(ValueError, match="randomise must be True or False"):
        tasks.get("speed", randomise="yes")


def test_randomised_gratings_and_starts():
    """The moving grating's ``randomise``: grating speeds, periods and widths within their
    ranges, starts within their spreads, from the key; the fixed experiment unchanged; a
    range beyond what the law holds for refused by name."""
    (a, sa), (b, sb), setup = _two_batches("moving_grating", 8)
    g, per, w = (np.asarray(a.info[k]) for k in ("g", "period", "width"))
    assert not np.allclose(g, np.asarray(b.info.g)) and not np.allclose(sa, sb)
    assert np.all(np.abs(g / 0.12) <= 0.5 + 1e-6) and np.all((per >= 0.04 - 1e-6) & (per <= 0.12 + 1e-6))
    assert np.all((w >= 0.45) & (w <= 0.8)) and np.all(np.abs(sa[:, 1]) <= 0.05) and np.all(np.abs(sa[:, 2]) <= 0.1)
    f, sf = tasks.get("moving_grating").batch(jax.random.PRNGKey(1), 4, setup)
    assert np.allclose(np.asarray(f.info.g) / 0.12, [-0.5, -0.25, 0.25, 0.5]) and np.all(np.asarray(f.info.width) == 0.6)
    assert np.all(np.asarray(sf) == np.array([0.3, 0.0, 0.0], np.float32))
    with pytest.raises(ValueError, match="ratio_range must be"):
        tasks.get("moving_grating", randomise=True, ratio_range=(-0.5, 0.9))
    with pytest.raises(ValueError, match="heading_spread must be a number in"):
        tasks.get("moving_grating", randomise=True, heading_spread=1.0)


def test_randomised_frontal_stops_and_starts():
    """The frontal task's ``randomise``: stop distances within their range, wall textures
    and starts from the key; the fixed experiment unchanged; a stop beyond the range's
    resolution refused by name."""
    (a, sa), (b, sb), setup = _two_batches("frontal", 4)
    d = np.asarray(a.info.stop_distance)
    assert not np.allclose(d, np.asarray(b.info.stop_distance)) and not np.allclose(sa, sb)
    assert np.all((d >= 0.3) & (d <= 0.6)) and np.all(np.abs(sa[:, 1]) <= 0.05) and np.all(np.abs(sa[:, 2]) <= 0.05)
    f, sf = tasks.get("frontal").batch(jax.random.PRNGKey(1), 2, setup)
    assert np.allclose(np.asarray(f.info.stop_distance), [0.3, 0.5]) and np.all(np.asarray(sf)[:, 1:] == 0)
    with pytest.raises(ValueError, match="stop_range must be"):
        tasks.get("frontal", randomise=True, stop_range=(0.3, 1.2))


def test_randomised_surface_planes():
    """The surface task's ``randomise``: slopes, tilts and distances within their spreads
    from the key; the fixed experiment unchanged; a slope beyond the estimate's range
    refused by name."""
    (a, _), (b, _), _ = _two_batches("surface", 8)
    sl, ti, d = (np.degrees(np.asarray(a.info.slope)), np.degrees(np.asarray(a.info.tilt)), np.asarray(a.info.depth))
    assert not np.allclose(sl, np.degrees(np.asarray(b.info.slope)))
    assert np.all(np.abs(sl) <= 60 + 1e-4) and np.all(np.abs(ti) <= 60 + 1e-4) and np.all(np.abs(d - 0.4) <= 0.1 + 1e-6)
    f = tasks.get("surface").worlds(jax.random.PRNGKey(1), 4)
    assert np.allclose(np.degrees(np.asarray(f.info.slope)), [-60, 0, 0, 25], atol=1e-4)
    assert np.all(np.asarray(f.info.depth) == np.float32(0.4))
    with pytest.raises(ValueError, match=r"max_slope must be a number in \[0, 70\]"):
        tasks.get("surface", randomise=True, max_slope=80.0)


def test_randomised_locust_targets():
    """The locust task's ``randomise``: box motions and distances within their spreads
    from the key; the fixed experiment unchanged; a spread that would put the box at the
    wall refused by name."""
    (a, _), (b, _), _ = _two_batches("locust", 8)
    m, box = np.asarray(a.info.motion), np.asarray(a.info.box)
    assert not np.allclose(m, np.asarray(b.info.motion))
    assert np.all(np.abs(m) <= 0.5) and np.all(np.abs(box - 0.5) <= 0.1 + 1e-6)
    f = tasks.get("locust").worlds(jax.random.PRNGKey(1), 2)
    assert np.all(np.asarray(f.info.box) == np.float32(0.5))
    with pytest.raises(ValueError, match=r"box_spread must be a number in \[0, 0.3\]"):
        tasks.get("locust", randomise=True, box_spread=0.35)


def test_randomised_odometry_corridors_and_starts():
    """The odometry task's ``randomise``: each batch one corridor (the calibration run's
    and its trials') whose width and wall texture come from the key, the off-centre starts
    in proportion to the width; the fixed experiment unchanged (0.6 m, 0.18 m offsets); a
    width too narrow for the off-centre starts refused by name."""
    (a, sa), (b, sb), setup = _two_batches("odometry", 7)
    wa, wb = np.asarray(a.info.width), np.asarray(b.info.width)
    assert np.all(wa == wa[0]) and wa[0] != wb[0] and 0.4 <= wa[0] <= 1.0 and not np.allclose(sa, sb)
    assert not np.allclose(np.asarray(a.scenes.textures.period)[0], np.asarray(b.scenes.textures.period)[0])  # another noise
    cond = np.asarray(a.info.condition)
    assert sa[0, 1] == 0 and np.all(np.abs(sa[1:, 1]) <= 0.3 * wa[0] + 1e-6)
    assert np.all(np.abs(sa[cond == 0, 1]) == 0)  # the centred runs
    f, sf = tasks.get("odometry").batch(jax.random.PRNGKey(1), 7, setup)
    assert np.all(np.asarray(f.info.width) == np.float32(0.6)) and np.all(np.abs(sf[:, 1]) <= 0.18)
    g, sg = tasks.get("odometry").batch(jax.random.PRNGKey(1), 7, setup)
    assert np.array_equal(sf, sg)
    with pytest.raises(ValueError, match="width_range must be"):
        tasks.get("odometry", randomise=True, width_range=(0.3, 1.0))


def test_randomised_bee_tunnels_and_starts():
    """The bee tunnel's ``randomise``: one texture per column of robots (shared across the
    widths, as the fixed experiment pairs them), each test tunnel's width within its spread
    (the calibration tunnel and the striped one as they are), starts within their spreads,
    from the key; the fixed experiment unchanged; an offset that would reach the wall of the
    narrowest tunnel refused by name."""
    (a, sa), (b, sb), _ = _two_batches("bee_tunnel", 13)
    w, nom = np.asarray(a.info.width), np.asarray(a.info.nominal)
    assert not np.allclose(w, np.asarray(b.info.width)) and not np.allclose(sa, sb)
    assert np.all(np.abs(w / nom - 1) <= 0.1 + 1e-6) and np.all(w[4:8] == np.float32(0.14)) and w[-1] == np.float32(0.14)
    assert np.all(np.abs(sa[:, 1]) <= 0.005) and np.all(np.abs(sa[:, 2]) <= 0.05)
    seed = np.asarray(a.scenes.textures.seed)[:, 0]  # each wall's texture (the walls share theirs)
    assert np.all(seed[:12].reshape(3, 4) == seed[:4]) and len(set(seed[:4])) == 4
    assert not np.array_equal(seed[:4], np.asarray(b.scenes.textures.seed)[:4, 0])
    f, fs = tasks.get("bee_tunnel").batch(jax.random.PRNGKey(1), 13, tasks.get("bee_tunnel").robot()[0])
    assert np.all(np.asarray(f.info.width) == np.asarray(f.info.nominal)) and np.all(fs[:, 1:] == 0)
    assert np.all(np.asarray(f.scenes.textures.seed)[:12, 0] == np.tile([6, 7, 8, 9], 3))
    with pytest.raises(ValueError, match=r"offset_spread must be a number in \[0, 0.0165\]"):
        tasks.get("bee_tunnel", randomise=True, width_spread=0.1, offset_spread=0.02)


def test_fixed_worlds_are_told_apart_from_randomised_ones():
    """``tune`` warns (``FixedWorldsWarning``) where the validation batch is the training
    batch: the speed task's fixed corridors and start, not its randomised ones."""
    from diffnav.tune import _same_worlds

    for randomise, same in ((False, True), (True, False)):
        task = tasks.get("speed", randomise=randomise)
        setup, _ = task.robot()
        a, sa = task.batch(jax.random.PRNGKey(1), 3, setup)
        b, sb = task.batch(jax.random.PRNGKey(2), 2, setup)
        assert _same_worlds(a, sa, b, sb) is same


def test_randomised_worlds_differ_by_key():
    task = tasks.get("centring", randomise=True)
    setup, _ = task.robot()
    a, sa = task.batch(jax.random.PRNGKey(1), 4, setup)
    b, sb = task.batch(jax.random.PRNGKey(2), 4, setup)
    assert not np.allclose(np.asarray(a.info.width), np.asarray(b.info.width)) and not np.allclose(sa, sb)
    w = np.asarray(a.info.width)
    assert np.all((w >= 0.4) & (w <= 0.9))


@pytest.mark.parametrize("name", tasks.list_tasks())
def test_every_tasks_bounds_lie_inside_the_declared_ranges_and_hold_the_defaults(name):
    """``Task.bounds``: the useful ranges a task declares name tunable numbers, lie inside
    their declared ranges and hold the defaults (``tune`` starts there)."""
    from diffnav.coordinates import tuning_ranges
    from diffnav.robot import params as P

    task = tasks.get(name)
    _, p = task.robot()
    flat, declared = P.flatten(p), P.ranges(p)
    names = tuple(task.tunable or flat)
    assert set(task.bounds) <= set(names), task.bounds
    for n, r in tuning_ranges(task, names, declared).items():
        assert r.contains(np.asarray(flat[n])), (n, r)
        if n in task.bounds:
            assert (r.low, r.high) == tuple(task.bounds[n]) and declared[n].contains(np.asarray([r.low, r.high]))


def test_tuning_ranges_merge_the_tasks_bounds_with_the_callers():
    from diffnav.coordinates import tuning_ranges
    from diffnav.robot import params as P
    from diffnav.search import _draw_ranges

    task = tasks.get("frontal")
    _, p = task.robot()
    names, declared = task.tunable, P.ranges(p)
    r = tuning_ranges(task, names, declared)
    assert (r["frontal.blur"].low, r["frontal.blur"].high, r["stop.softness"].high) == (1.0, 3.0, 0.5)
    r = tuning_ranges(task, names, declared, {"frontal.blur": (0.5, 2.0)})  # the caller's replaces the task's
    assert (r["frontal.blur"].low, r["frontal.blur"].high, r["stop.softness"].high) == (0.5, 2.0, 0.5)
    assert r["frontal.blur"].unit == "px"
    assert _draw_ranges(task, names, declared, None)["frontal.blur"].low == 1.0  # search draws inside them too
    for bounds, match in (({"frontal.blur": (2.0, 1.0)}, r"bounds: frontal.blur must be \(low, high\) with low < high"),
                          ({"frontal.blur": (1.0, 9.0)}, r"both in \[0, 8\] px"),
                          ({"frontal.blur": 3.0}, r"bounds: frontal.blur must be \(low, high\), got 3.0"),
                          ({"ring.blur": (1.0, 2.0)}, "'ring.blur' is not among the tuned names"),
                          ([("frontal.blur", (1, 2))], "bounds must map parameter names")):
        with pytest.raises(ValueError, match=match):
            tuning_ranges(task, names, declared, bounds)


def test_tune_stays_inside_its_bounds_and_a_start_outside_is_refused():
    """With ``bounds``, the plan ``tune`` compiles maps every unconstrained value, however
    far a learning rate takes it, inside them; a start outside them is refused before
    anything compiles. (That a checkpoint of other bounds is refused: the compile-once
    test.)"""
    from diffnav.robot import params as P

    task = _surface()
    setup, p0 = task.setup(quick=True)
    base = P.as_arrays(p0)
    plan = T._plan(base, ("peering.baseline",), setup, optimizer=None, learning_rate=3.0, clip_norm=1.0,
                   gradient="auto", task=task, bounds={"peering.baseline": (0.004, 0.006)})
    (name, r), = plan.ranges
    assert (name, r.low, r.high) == ("peering.baseline", 0.004, 0.006)
    for z in (-1e3, -30.0, float(plan.z[name]), 30.0, 1e3):
        assert 0.004 <= float(T.from_unconstrained(jnp.float32(z), r)) <= 0.006
    # without bounds of its own: the task's (surface: 1 mm to 1.05 texture periods)
    (_, r0), = T._plan(base, ("peering.baseline",), setup, optimizer=None, learning_rate=3.0, clip_norm=1.0,
                       gradient="auto", task=task).ranges
    assert (r0.low, r0.high) == (0.001, 0.0105)
    with pytest.raises(ValueError, match=r"peering.baseline = 0.005 starts outside its tuning range \[0.02, 0.03\] m"):
        T.tune(task, names=("peering.baseline",), bounds={"peering.baseline": (0.02, 0.03)}, iterations=1,
               progress=False)
