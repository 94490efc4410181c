"""The composable robot: parts, parameters and their ranges, the closed loop, gradients."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rendering as R
from diffnav import robot as rb
from diffnav.robot import controllers as C
from diffnav.robot import estimators as E
from diffnav.robot import params as P

CAP = R.Capacity(walls=2, boxes=1, cylinders=1, planes=1, spheres=0, quads=0, textures=4)
LEAN = R.Capacity(walls=2, boxes=0, cylinders=0, planes=0, spheres=0, quads=0, textures=2)


@pytest.fixture(scope="module")
def corridor():
    return R.worlds.corridor(8.0, 0.6, left=R.textures.noise(0.04, seed=2), right=R.textures.noise(0.04, seed=3),
                             capacity=CAP)


@pytest.fixture(scope="module")
def lean():
    # a lean capacity (two walls): the gradient of a rollout over the default capacity's six
    # primitive kinds takes XLA about 33 s to compile (8 s with two walls)
    return R.worlds.corridor(8.0, 0.6, floor=None, capacity=LEAN)


def test_controllers_signs_and_fixed_points():
    assert float(C.imbalance(2.0, 1.0)) > 0
    assert float(C.centring(0.5, 0.5, gain=2.0, damping=1.0, dt=0.1)) < 0  # faster on the left: turn right
    assert float(C.imbalance(0.0, 0.0)) == 0.0
    W, S = 0.6, 1.0
    v = S * W / 4  # on the midline wL = wR = v / (W/2)
    assert float(C.speed_control(v, v / (W / 2), v / (W / 2), setpoint=S, gain=0.5)) == pytest.approx(v)
    assert float(E.distance2_rate(0.0, 1.0)) == 0.0
    assert float(E.distance2_rate(2.0, 2.0)) == pytest.approx(4.0)
    assert float(C.frontal_stop(0.1, 0.1, stop_distance=0.2)) == 0.0


def test_imbalance_with_a_motion_floor_fades_to_zero_at_a_standstill():
    # floor 0: exactly the plain ratio; a floor: the plain ratio where the image speeds'
    # sum is far above it, a smooth fall to 0 where the robot stands and both are noise
    for wl, wr in [(2.0, 1.0), (0.3, 0.5), (0.0, 0.0), (1e-3, -2e-3)]:
        assert float(C.imbalance(wl, wr, floor=0.0)) == float(C.imbalance(wl, wr))
    assert float(C.imbalance(0.5, 0.3, floor=0.1)) == pytest.approx(0.25 / (1 + 0.1**2 / 0.8**2), rel=1e-6)
    assert abs(float(C.imbalance(3e-3, -1e-3, floor=0.1))) < 1e-3  # the plain ratio: 2
    assert float(C.imbalance(0.0, 0.0, floor=0.1)) == 0.0
    # smooth and finite in the speeds and the floor, traced, at a standstill too
    f = jax.jit(jax.grad(lambda w, fl: C.imbalance(w, 0.0, floor=fl), argnums=(0, 1)))
    for w in (0.0, 1e-3, 0.5):
        assert all(np.isfinite(float(g)) for g in f(jnp.float32(w), jnp.float32(0.1)))
    assert float(f(jnp.float32(0.0), jnp.float32(0.1))[0]) == 0.0
    # the centring part: a standing robot's imbalance (plain ratio 3) fades with the floor
    bus = {"t": jnp.float32(1.0), "dt": 0.1, "omega_left": jnp.float32(2e-3), "omega_right": jnp.float32(-1e-3)}
    part = C.Centring()
    imbs = {}
    for fl in (0.0, 0.1):
        params = C.CentringParams(motion_floor=fl)
        state, _ = part.init(params, bus)
        imbs[fl] = float(part.step(params, state, bus)[1]["imbalance"])
    assert imbs[0.0] == pytest.approx(3.0, rel=1e-4) and abs(imbs[0.1]) < 1e-3


@pytest.mark.parametrize("tau", [0.0, 0.5, 2.0])
def test_filtered_rate_is_a_first_order_low_pass_of_the_difference(tau):
    dt = 0.1
    # a unit step of the imbalance: one spike 1 / dt without the filter, else a rate of
    # 1 / (tau + dt) decaying by tau / (tau + dt) a step, whose sum times dt is the step
    rates, prev_imb, prev_rate = [], 0.0, 0.0
    for imb in [0.0, 1.0] + [1.0] * 200:
        r = float(C.filtered_rate(imb, prev_imb, prev_rate, time_constant=tau, dt=dt))
        rates.append(r)
        prev_imb, prev_rate = imb, r
    assert rates[1] == pytest.approx(1.0 / (tau + dt), rel=1e-6)
    assert rates[2] == pytest.approx(rates[1] * tau / (tau + dt), rel=1e-5, abs=1e-7)
    assert sum(rates) * dt == pytest.approx(1.0, rel=1e-4)
    assert float(C.centring(0.2, 0.1, gain=2.0, damping=1.0, dt=dt, rate=rates[1])) == pytest.approx(
        -2.0 * (0.2 + rates[1]), rel=1e-6)
    # traced and differentiable in the time constant
    g = jax.grad(lambda t: C.filtered_rate(1.0, 0.0, 0.0, time_constant=t, dt=dt))(jnp.float32(tau))
    assert float(g) == pytest.approx(-1.0 / (tau + dt) ** 2, rel=1e-5)


def test_rate_filter_damps_the_centring_commands_step(corridor):
    robot = rb.corridor_robot(horizon=30)
    base = robot.default_params()
    turns = {}
    for tau in (0.0, 0.5):
        p = _with(base, "centring.rate_filter", tau)
        _, sig = jax.jit(rb.rollout)(robot, p, corridor, jax.random.PRNGKey(0), jnp.array([0.3, 0.12, 0.0]))
        turns[tau] = np.asarray(sig["turn_command"])
    assert np.all(np.isfinite(turns[0.5]))
    # off the midline the unfiltered rate term's first difference kicks the command; the
    # filtered one is gentler step to step
    assert np.abs(np.diff(turns[0.5])).max() < np.abs(np.diff(turns[0.0])).max()


def _with(params, path, value):
    return P.replace(params, {path: value})


@pytest.mark.parametrize("path, value, match", [
    ("speed.setpoint", 0.0, r"params.speed.setpoint must be in \(0, 20\] rad/s"),
    ("centring.gain", float("nan"), "params.centring.gain must be finite"),
    ("speed.initial", -0.1, r"params.speed.initial must be in \(0, 1\]"),
    ("body.lag", 0.0, r"params.body.lag must be in \(0, 5\]"),
    ("lateral.ref_step", 2.5, r"params.lateral.ref_step must be in \(0, 2\]"),  # the Lanczos taps reach 2 units
])
def test_bad_params_name_the_parameter_and_its_range(path, value, match, corridor):
    robot = rb.corridor_robot(speed_control=True, horizon=2)
    with pytest.raises(ValueError, match=match):
        rb.rollout(robot, _with(robot.default_params(), path, value), corridor, jax.random.PRNGKey(0),
                   jnp.array([0.3, 0.0, 0.0]))


def test_params_paths_ranges_and_wrong_structure(corridor):
    robot = rb.corridor_robot()
    p = robot.default_params()
    flat = P.flatten(p)
    assert flat["centring.gain"] == 2.0 and flat["lateral.ref_step"] == 1.0
    assert P.ranges(p)["centring.gain"].describe() == "[0, 20] rad/s"
    with pytest.raises(ValueError, match="unknown parameter 'centring.gian'"):
        P.replace(p, {"centring.gian": 1.0})
    with pytest.raises(ValueError, match="params must hold the parameters of the parts"):
        rb.rollout(robot, P.Bundle(centring=p.centring), corridor, jax.random.PRNGKey(0), jnp.zeros(3))
    with pytest.raises(ValueError, match="params must be a diffnav.robot.Bundle"):
        rb.rollout(robot, {"centring": 1.0}, corridor, jax.random.PRNGKey(0), jnp.zeros(3))


def _warm(**k):
    return rb.corridor_robot(horizon=20, lateral=rb.LateralSpeeds(window_deg=40.0, window="hann", **k))


WARM_POSE = (0.3, 0.08, 0.1)


def test_warm_started_lateral_speeds_carry_their_shifts_and_read_the_same_corridor(lean):
    """``LateralSpeeds(warm_start=True)``: the state holds the last step's shifts beside
    the ring; in a textured corridor (about 1.5 units a step) the image speeds are those
    of the cold start within 0.5 %; ``levels > 1`` is refused. (The linearised
    derivative's rollout gradient: the slow test below.)"""
    pose = jnp.array(WARM_POSE)
    key = jax.random.PRNGKey(0)
    cold, warm = _warm(), _warm(warm_start=True)
    p = cold.default_params()
    fc, sc = jax.jit(lambda s, k, x: rb.rollout(cold, p, s, k, x))(lean, key, pose)
    fw, sw = jax.jit(lambda s, k, x: rb.rollout(warm, p, s, k, x))(lean, key, pose)
    np.testing.assert_allclose(sw.omega_left[1:], sc.omega_left[1:], rtol=5e-3, atol=1e-3)
    np.testing.assert_allclose(sw.omega_right[1:], sc.omega_right[1:], rtol=5e-3, atol=1e-3)
    ring, shifts = fw.parts["lateral"]
    assert ring.shape == (250,) and shifts.shape == (2,)
    unit, sin2 = 2 * math.pi / 250, E._lateral_windows(250, 40.0, "hann")[1]
    np.testing.assert_allclose(float(shifts[0]) * unit / warm.dt / sin2, float(sw.omega_left[-1]), rtol=1e-5)
    with pytest.raises(ValueError, match="warm_start needs levels=1"):
        rb.LateralSpeeds(warm_start=True, levels=2)


@pytest.mark.slow  # about 30 s: two rollout gradients' compiles
def test_warm_started_linearised_rollout_gradient_is_the_exact_ones(lean):
    """Warm-started, the linearised derivative's rollout gradient by the centring gain is
    within 2 % of the exact one's in a textured corridor."""
    pose, key = jnp.array(WARM_POSE), jax.random.PRNGKey(0)
    p = _warm().default_params()

    def grad(robot):
        return float(jax.jit(jax.grad(lambda g, s, x: jnp.mean(rb.rollout(
            robot, P.replace(p, {"centring.gain": g}), s, key, x)[1].pose[:, 1] ** 2)))(jnp.float32(2.0), lean, pose))

    exact = grad(_warm(warm_start=True))
    lin = grad(_warm(warm_start=True, derivative="linearised"))
    assert abs(lin - exact) < 0.02 * abs(exact), (lin, exact)


@pytest.mark.parametrize("levels", [pytest.param(1, marks=pytest.mark.slow), 2])  # 1: the moving grating's path
def test_lateral_speeds_energy_floor_acts_on_both_i2a_paths(lean, levels):
    """``params.lateral.energy_floor`` (relative to the rings' contrast) reaches the local
    I2A (``levels=1``) and the FFT one (``levels > 1``) alike: the largest floor (1, above
    these walls' relative texture) holds the image speeds well below the free ones, one far
    below the texture changes them by under 1 %; a negative one is refused before
    anything compiles."""
    pose, key = jnp.array([0.3, 0.08, 0.1]), jax.random.PRNGKey(0)

    robot = rb.corridor_robot(horizon=6, lateral=rb.LateralSpeeds(levels=levels))
    p = robot.default_params()
    run = jax.jit(lambda f, s, k, x: rb.rollout(robot, P.replace(p, {"lateral.energy_floor": f}), s, k, x)[1])

    def speeds(floor):  # a traced parameter: one compilation for every floor
        sig = run(jnp.float32(floor), lean, key, pose)
        return np.abs(np.asarray(sig.omega_left[1:])) + np.abs(np.asarray(sig.omega_right[1:]))

    none, low, high = speeds(0.0), speeds(1e-9), speeds(1.0)
    assert np.all(none > 0.1), none
    np.testing.assert_allclose(low, none, rtol=1e-2)
    assert np.all(high < 0.85 * none), (high, none)  # measured: 0.71-0.73 of them (local), 0.77-0.78 (two levels)
    with pytest.raises(ValueError, match=r"lateral.energy_floor must be in \[0, 1\]"):
        P.check(P.replace(p, {"lateral.energy_floor": -1e-5}))


def test_bad_composition_and_start(corridor):
    with pytest.raises(ValueError, match="robot horizon must be an integer >= 1"):
        rb.corridor_robot(horizon=0)
    with pytest.raises(ValueError, match="robot dt must be"):
        rb.corridor_robot(dt=-0.1)
    with pytest.raises(ValueError, match=r"part 'centring' \(Centring\) reads \['omega_left', 'omega_right'\]"):
        rb.Robot((rb.RingSensor(), rb.Centring(), rb.CruiseSpeed()))
    with pytest.raises(ValueError, match="names are unique|must be unique"):
        rb.Robot((rb.RingSensor(), rb.RingSensor(), rb.LateralSpeeds(), rb.Centring(), rb.CruiseSpeed()))
    obst = R.worlds.corridor_with_obstacle(capacity=CAP)
    robot = rb.corridor_robot(horizon=2)
    with pytest.raises(ValueError, match="within 0.05 m of a box"):
        robot.reset(jax.random.PRNGKey(0), robot.default_params(), obst, [2.0, 0.2, 0.0])
    with pytest.raises(ValueError, match="within 0.05 m of a wall"):
        robot.reset(jax.random.PRNGKey(0), robot.default_params(), corridor, [1.0, 0.27, 0.0])
    with pytest.raises(ValueError, match="pose must be finite"):
        rb.check_clearance(corridor, [np.inf, 0.0, 0.0], 0.05)


def test_start_outside_the_corridor_is_refused_by_corridor_tasks(corridor):
    """y = 0.5 in a 0.6 m corridor: clear of every object, but outside the walls."""
    import tasks

    task = tasks.get("centring")
    robot, _ = task.robot()
    rb.check_clearance(corridor, [0.3, 0.5, 0.0], 0.05)  # the footprint is clear
    with pytest.raises(ValueError, match="outside the corridor"):
        task.check_start(corridor, [0.3, 0.5, 0.0], robot)


def test_clearance_from_the_geometry(corridor):
    assert float(rb.clearance(corridor, jnp.array([1.0, 0.1]))) == pytest.approx(0.2, abs=1e-5)
    obst = R.worlds.corridor_with_obstacle(capacity=CAP)  # a box on the left wall, 2 m in
    d = float(rb.clearance(obst, jnp.array([2.0, -0.2])))
    assert 0 < d < 0.3
    g = jax.grad(lambda y: rb.clearance(corridor, jnp.stack([1.0, y])))(0.1)
    assert float(g) == pytest.approx(-1.0, abs=1e-4)  # nearer the left wall


def test_collision_is_reported_not_nan(corridor):
    robot = rb.corridor_robot(horizon=40)
    p = _with(_with(robot.default_params(), "centring.gain", 1e-3), "centring.damping", 0.0)
    st, sig = jax.jit(rb.rollout)(robot, p, corridor, jax.random.PRNGKey(0), jnp.array([0.3, 0.0, 1.2]))
    assert bool(st.collided) and bool(sig.collided[-1])
    # it stops at the contact (the footprint touching the wall), not a step into it
    assert abs(float(jnp.min(sig.clearance))) < 1e-5
    for leaf in jax.tree_util.tree_leaves(sig):
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            assert np.all(np.isfinite(np.asarray(leaf)))


def test_contact_is_continuous_in_the_parameters(corridor):
    """A robot driving into the wall: where it stops, and its mean speed, are continuous in
    its start heading, and their gradient matches central differences over headings whose
    contacts fall anywhere within a step (stopped at the start of the next step instead,
    the pose jumped by a step's length as the contact crossed a step)."""
    robot = rb.Robot(parts=(rb.CruiseSpeed(), rb.ConstantTurn()), horizon=60)
    p = robot.default_params()

    @jax.jit
    def final(h):
        _, sig = rb.rollout(robot, p, corridor, jax.random.PRNGKey(0), jnp.stack([0.3, 0.0, h]))
        return sig.pose[-1, 0] + jnp.mean(sig.speed), sig.collided[-1]

    assert all(bool(final(jnp.float32(h))[1]) for h in (0.4, 0.6))  # every one hits the wall
    final = jax.jit(lambda h, f=final: f(h)[0])

    hs = np.linspace(0.4, 0.6, 41)
    xs = np.array([float(final(jnp.float32(h))) for h in hs])
    # no jump: each change within 3x the typical one (measured: 1.5x; stopped at the start
    # of the next step, the final pose jumped by up to a step, 11x the typical change)
    d = np.abs(np.diff(xs))
    assert np.max(d) < 3 * np.median(d), d
    for h in hs[::8]:
        g = float(jax.grad(final)(jnp.float32(h)))
        e = 1e-3
        fd = (float(final(jnp.float32(h + e))) - float(final(jnp.float32(h - e)))) / (2 * e)
        assert g == pytest.approx(fd, rel=0.02, abs=1e-3), h


def test_jit_needs_no_wrapper_and_batches_trace_once(corridor):
    robot = rb.corridor_robot(horizon=6)
    assert hash(robot) == hash(rb.corridor_robot(horizon=6)) and not jax.tree_util.tree_leaves(robot)
    p = robot.default_params()
    traces = []

    def f(scene, k, x):  # the scene is an argument: captured as a constant it compiles slowly
        traces.append(1)
        return rb.rollout(robot, p, scene, k, x)[1].pose

    poses = jnp.array([[0.3, 0.1, 0.0], [0.5, -0.1, 0.05], [0.4, 0.0, -0.05]])
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    batched = jax.jit(jax.vmap(f, (None, 0, 0)))(corridor, keys, poses)
    one = jax.jit(f)
    looped = np.stack([np.asarray(one(corridor, keys[i], poses[i])) for i in range(3)])
    np.testing.assert_allclose(batched, looped, atol=2e-4)
    assert len(traces) == 2  # one trace for the batch, one for the single robot


@pytest.mark.slow  # a third compilation of the rollout (the default run's budget)
def test_jit_of_rollout_itself_matches_the_wrapped_rollout(corridor):
    """``jax.jit(rb.rollout)`` on the robot itself, no wrapper (the README's first snippet):
    the robot is a static, hashable pytree with no leaves, so it jits as an argument."""
    robot = rb.corridor_robot(horizon=6)
    p = robot.default_params()
    key, pose = jax.random.PRNGKey(1), jnp.array([0.3, 0.1, 0.0])
    direct = jax.jit(rb.rollout)(robot, p, corridor, key, pose)[1].pose
    wrapped = jax.jit(lambda s, k, x: rb.rollout(robot, p, s, k, x)[1].pose)(corridor, key, pose)
    np.testing.assert_allclose(direct, wrapped, atol=2e-4)


def test_noise_gives_variability(corridor):
    robot = rb.corridor_robot(horizon=10, noise=True)
    p = P.replace(robot.default_params(), {"ring.image_noise": 0.01, "body.actuator_noise": 0.05})
    f = jax.jit(jax.vmap(lambda s, k: rb.rollout(robot, p, s, k, jnp.array([0.3, 0.0, 0.0]))[0].body.travelled,
                         (None, 0)))
    d = np.asarray(f(corridor, jax.random.split(jax.random.PRNGKey(0), 4)))
    assert d.std() > 0 and np.all(np.isfinite(d))


# -- a part written outside the package plugs in without touching diffnav -----------------

@rb.params_dataclass
class WallFollowParams:
    target: float = rb.param(0.15, low=0.0, high=1.0, low_open=True, unit="m", doc="distance to keep from the wall")
    gain: float = rb.param(4.0, low=0.0, high=50.0, unit="rad/s per m")


@rb.part
class WallFollower(rb.Part):
    """Keeps ``target`` m from the left wall by its depth at +90 deg (a range sensor part of
    its own, reading the scene), damped by the heading."""

    name = "follow"
    Params = WallFollowParams
    reads = ("scene", "pose")
    writes = ("turn_command", "left_range")

    def step(self, params, state, bus):
        d = R.render_depth(bus["scene"], R.Ring(n_units=4), bus["pose"]).depth[1]
        return (), {"turn_command": params.gain * (d - params.target) - 2.0 * bus["pose"][2], "left_range": d}


def test_a_controller_written_outside_the_package(lean):
    robot = rb.Robot((WallFollower(), rb.CruiseSpeed()), horizon=200)
    assert "left_range" in robot.signal_names()
    p = robot.default_params()
    sig = jax.jit(rb.rollout)(robot, p, lean, jax.random.PRNGKey(0), jnp.array([0.3, 0.0, 0.0]))[1]
    assert abs(float(sig.left_range[-1]) - 0.15) < 0.01 and not bool(sig.collided[-1])
    g = jax.grad(lambda t: jnp.mean(rb.rollout(robot, P.replace(p, {"follow.target": t}), lean,
                                               jax.random.PRNGKey(0), jnp.array([0.3, 0.0, 0.0]))[1].pose[-20:, 1]))(0.15)
    assert float(g) == pytest.approx(-1.0, abs=0.1)  # further from the left wall: y goes down
    with pytest.raises(ValueError, match=r"params.follow.target must be in \(0, 1\] m"):
        rb.rollout(robot, P.replace(p, {"follow.target": 0.0}), lean, jax.random.PRNGKey(0), jnp.zeros(3))


def test_egomotion_part_integrates_a_path():
    room = R.worlds.textured_room(n_objects=0, seed=1)
    robot = rb.Robot((rb.RingPairSensor(separation=0.04, acceptance=2.0, samples=4), rb.Egomotion(separation=0.04),
                      rb.CruiseSpeed(), rb.ConstantTurn()), horizon=10, dt=0.25)
    p = P.replace(robot.default_params(), {"cruise.speed": 0.16, "rings.blur": 1.0, "turn.rate": 0.2})
    sig = jax.jit(rb.rollout)(robot, p, room, jax.random.PRNGKey(0), jnp.array([-0.5, 0.0, 0.0]))[1]
    # the sensors see the world at the start of a step (before the body moves): the estimate
    # of step k is the pose after step k - 1
    true, est = np.asarray(sig.pose[-2]), np.asarray(sig.ego_pose[-1])
    path = float(sig.travelled[-2])
    assert path > 0.3 and np.hypot(*(true[:2] - est[:2])) < 0.03 * path
    assert abs(true[2] - est[2]) < math.radians(1.0)


@pytest.mark.slow  # 10-20 s: the default run's 10-minute budget
def test_egomotion_refine_under_jit():
    import diffnav as dn

    rng = np.random.default_rng(0)
    base = dn.blur_ring(jnp.asarray(rng.random(250), jnp.float32), 3.0)
    front = dn.shift_ring(base, 1.5)
    cur = 0.5 * (base + front)
    eager = dn.egomotion.egomotion(base, front, cur, separation=0.04, refine=2)
    jitted = jax.jit(lambda a, b, c: dn.egomotion.egomotion(a, b, c, separation=0.04, refine=2))(base, front, cur)
    np.testing.assert_allclose(float(jitted.distance), float(eager.distance), rtol=1e-3)  # float32, fused differently


def test_ring_windows_are_concrete_under_jit():
    import diffnav as dn

    w = jax.jit(lambda x: x * jnp.sum(jnp.asarray(dn.ring_windows(60, (math.pi / 2,), 0.5, shape="box"))))(1.0)
    assert float(w) > 0


def test_grad_decay_keeps_values_and_scales_the_carried_gradient():
    from diffnav.robot.env import _fade

    x = jnp.float32(3.0)
    assert float(_fade(x, 0.25)) == 3.0
    assert float(jax.grad(lambda v: _fade(v, 0.25) ** 2)(x)) == pytest.approx(0.25 * 6.0)
    key = jax.random.PRNGKey(0)
    assert _fade(key, 0.5) is key  # integer leaves pass
    with pytest.raises(ValueError, match=r"grad_decay must be a number in \(0, 1\]"):
        rb.corridor_robot().replace(grad_decay=0.0)


def test_tangent_bound_scales_only_tangents_beyond_it():
    from diffnav.robot.env import bound_tangent

    def f(v):
        return bound_tangent({"big": v * jnp.array([1e15, -2e15, 0.0]), "small": 3.0 * v,
                              "key": jax.random.PRNGKey(0)}, 1e12)

    out, dt = jax.jvp(f, (jnp.float32(2.0),), (jnp.float32(1.0),))
    np.testing.assert_array_equal(np.asarray(out["big"]), np.asarray([2e15, -4e15, 0.0], np.float32))  # values kept
    np.testing.assert_allclose(np.asarray(dt["big"]), [0.5e12, -1e12, 0.0], rtol=1e-6)  # its largest to the bound
    assert float(dt["small"]) == 3.0  # a leaf within the bound is exact
    # under vmap each tangent on its own; a NaN tangent passes (it is flagged, not hidden)
    _, dts = jax.vmap(lambda t: jax.jvp(f, (jnp.float32(2.0),), (t,)))(jnp.array([1e-6, 1.0, jnp.nan], jnp.float32))
    big = np.asarray(dts["big"])
    np.testing.assert_allclose(big[0], [1e9, -2e9, 0.0], rtol=1e-6)
    np.testing.assert_allclose(big[1], [0.5e12, -1e12, 0.0], rtol=1e-6)
    assert np.all(np.isnan(big[2][:2]))
    with pytest.raises(ValueError, match="tangent_bound must be None or a finite number > 0"):
        rb.corridor_robot().replace(tangent_bound=0.0)
    # reverse mode cannot pass the bound: tune refuses it by name, and "auto" takes forward mode
    from diffnav import tune as T

    robot, z = rb.corridor_robot().replace(tangent_bound=1e6), {"a": jnp.zeros(T.FORWARD_MAX + 1)}
    with pytest.raises(ValueError, match="reverse mode does not pass a robot's tangent_bound"):
        T._resolve_gradient("reverse", z, robot)
    assert T._resolve_gradient("auto", z, robot) == "forward"
    assert T._resolve_gradient("auto", z, rb.corridor_robot()) == "reverse"


def test_bounds_keep_zero_derivatives_symbolic():
    """A leaf no parameter reaches (a detached map) keeps a symbolic zero through either
    bound, so a ``scan`` carries no derivative for it. (Instantiated zeros cost the
    clutter task's step 1.50 s against 0.58 s, path integration's 2.06 s against 0.61 s.)"""
    from diffnav.robot.env import bound_cotangent, bound_tangent

    def run(bound):
        def f(x):
            def body(c, _):
                c = bound(c, 1e12)
                return (2.0 * c[0], c[1] + 1.0), None

            return jax.lax.scan(body, (x, jnp.zeros(5)), None, length=3)[0][0]
        return f

    def carries(jaxpr):
        return [e.params["num_carry"] for e in jaxpr.jaxpr.eqns if e.primitive.name == "scan"]

    fwd = jax.make_jaxpr(lambda x: jax.jvp(run(bound_tangent), (x,), (jnp.float32(1.0),)))(jnp.float32(1.0))
    assert carries(fwd) == [3]  # x, the zeros and x's tangent: none for the zeros
    assert float(jax.jvp(run(bound_tangent), (jnp.float32(1.0),), (jnp.float32(1.0),))[1]) == 8.0
    rev = jax.make_jaxpr(jax.grad(run(bound_cotangent)))(jnp.float32(1.0))
    assert all(n <= 1 for n in carries(rev)[1:])  # the backward scan carries x's cotangent alone
    assert float(jax.grad(run(bound_cotangent))(jnp.float32(1.0))) == 8.0


def test_cotangent_bound_scales_only_cotangents_beyond_it():
    """Reverse mode's twin of the tangent bound: what each leaf passes back is scaled down
    to the bound where its largest element exceeds it, per robot under ``vmap``."""
    from diffnav import tune as T
    from diffnav.robot.env import bound_cotangent

    w = jnp.array([1e15, -2e15, 0.0], jnp.float32)

    def f(v, scale):
        x = bound_cotangent({"big": v * jnp.ones(3), "small": v, "key": jax.random.PRNGKey(0)}, 1e12)
        return scale * jnp.sum(w * x["big"]) + 3.0 * x["small"]

    np.testing.assert_allclose(float(jax.grad(f)(jnp.float32(2.0), 1.0)), 1e12 * (0.5 - 1.0) + 3.0, rtol=1e-6)
    assert float(jax.grad(f)(jnp.float32(2.0), 1e-6)) == pytest.approx(1e9 * (1 - 2) + 3.0, rel=1e-6)  # within
    g = jax.vmap(jax.grad(f), in_axes=(None, 0))(jnp.float32(2.0), jnp.array([1e-6, 1.0, jnp.nan], jnp.float32))
    np.testing.assert_allclose(np.asarray(g[:2]), [1e9 * (1 - 2) + 3.0, 1e12 * (0.5 - 1.0) + 3.0], rtol=1e-6)
    assert np.isnan(float(g[2]))  # a NaN cotangent passes (flagged, not hidden)
    with pytest.raises(ValueError, match="cotangent_bound must be None or a finite number > 0"):
        rb.corridor_robot().replace(cotangent_bound=-1.0)
    with pytest.raises(ValueError, match="exclude each other"):
        rb.corridor_robot().replace(tangent_bound=1e6, cotangent_bound=1e6)
    # tune bounds the mode it runs; forward mode cannot pass a cotangent bound
    plain = rb.corridor_robot()
    assert T.bounded(plain, "reverse").cotangent_bound == T.TANGENT_BOUND
    assert T.bounded(plain, "forward").tangent_bound == T.TANGENT_BOUND
    robot, z = plain.replace(cotangent_bound=1e6), {"a": jnp.zeros(2)}
    with pytest.raises(ValueError, match="forward mode does not pass a robot's cotangent_bound"):
        T._resolve_gradient("forward", z, robot)
    assert T._resolve_gradient("auto", z, robot) == "reverse"
    assert T.bounded(robot, "reverse") is robot  # its own bound kept


@pytest.mark.slow  # 8-11 s (two rollouts' forward-mode programs): the default run's 10-minute budget
def test_tangent_bound_leaves_an_ordinary_rollouts_derivative_exact(corridor):
    """A rollout's forward-mode derivative is the same, to float32 rounding, with the
    bound that ``tune`` takes (1e12) as without."""
    from diffnav import tune as T

    robot = rb.corridor_robot(n_units=60, horizon=12)
    params = P.as_arrays(robot.default_params())
    pose = jnp.array([1.5, 0.05, 0.1], jnp.float32)

    @jax.jit
    def run(robot, gain, scene, pose):
        def f(g):
            p = P.replace(params, {"centring.gain": g})
            return rb.rollout(robot, p, scene, jax.random.PRNGKey(0), pose)[1].pose[-1]

        return jax.jvp(f, (gain,), (jnp.float32(1.0),))[1]

    g = jnp.float32(2.0)
    exact = np.asarray(run(robot, g, corridor, pose))
    assert np.abs(exact).max() > 0
    # another program (XLA fuses the scale's multiply by 1 differently): measured 4e-6 apart
    np.testing.assert_allclose(np.asarray(run(T.bounded(robot, "forward"), g, corridor, pose)), exact, rtol=1e-4)

    @jax.jit
    def grad(robot, gain, scene, pose):
        def f(g):
            p = P.replace(params, {"centring.gain": g})
            return rb.rollout(robot, p, scene, jax.random.PRNGKey(0), pose)[1].pose[-1, 1]

        return jax.grad(f)(gain)

    # reverse mode's bound the same. (Reverse mode's program rolls out a trajectory 1e-5 of
    # itself away from forward mode's, float32 fused otherwise: measured -0.008459 against
    # -0.008327, a central difference at 0.5 % steps -0.008355)
    rev = float(grad(robot, g, corridor, pose))
    assert rev == pytest.approx(float(exact[1]), rel=0.03)
    assert float(grad(T.bounded(robot, "reverse"), g, corridor, pose)) == pytest.approx(rev, rel=1e-4)


def test_weaving_turn_is_its_formula_and_traced():
    part = C.WeavingTurn()
    p = part.Params().replace(bias=0.1, amplitude=0.4, period=4.0)
    f = jax.jit(lambda p, t: part.step(p, (), {"t": t})[1]["turn_command"])
    assert float(f(p, 1.0)) == pytest.approx(0.1 + 0.4 * math.sin(2 * math.pi / 4))
    assert float(jax.grad(lambda a: f(p.replace(amplitude=a), 1.0))(0.4)) == pytest.approx(1.0)
