"""The closed-loop simulation core: controllers, validation, batching, gradients."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rendering as R
from diffnav import controllers as C
from diffnav import sim

CAP = R.Capacity(walls=2, boxes=1, cylinders=1, planes=1, spheres=0, quads=0, textures=4)


@pytest.fixture(scope="module")
def corridor():
    return R.worlds.corridor(8.0, 0.6, left=R.textures.noise(0.04, seed=2), right=R.textures.noise(0.04, seed=3),
                             capacity=CAP)


def test_controllers_signs_and_fixed_points():
    assert float(C.imbalance(2.0, 1.0)) > 0
    assert float(C.centring(0.5, 0.5, gain=2.0, damping=1.0, dt=0.1)) < 0  # faster on the left: turn right
    assert float(C.imbalance(0.0, 0.0)) == 0.0
    W, S = 0.6, 1.0
    v = S * W / 4  # on the midline wL = wR = v / (W/2)
    assert float(C.speed_control(v, v / (W / 2), v / (W / 2), setpoint=S, gain=0.5)) == pytest.approx(v)
    assert float(C.distance2_rate(0.0, 1.0)) == 0.0
    assert float(C.distance2_rate(2.0, 2.0)) == pytest.approx(4.0)
    assert float(C.frontal_stop(0.1, 0.1, stop_distance=0.2)) == 0.0


@pytest.mark.parametrize("kwargs, match", [
    (dict(speed_setpoint=0.0), "params.speed_setpoint must be > 0"),
    (dict(centring_gain=float("nan")), "params.centring_gain must be finite"),
    (dict(cruise_speed=-0.1), "params.cruise_speed must be >= 0"),
    (dict(lag=0.0), "params.lag must be > 0"),
])
def test_bad_params(kwargs, match, corridor):
    env = sim.Env(sim.Config(horizon=2))
    with pytest.raises(ValueError, match=match):
        sim.rollout(env, sim.Params(**kwargs), corridor, jax.random.PRNGKey(0), jnp.array([0.3, 0.0, 0.0]))


def test_bad_config_and_start(corridor):
    with pytest.raises(ValueError, match="config.horizon must be an integer >= 1"):
        sim.Config(horizon=0)
    with pytest.raises(ValueError, match="config.dt must be"):
        sim.Config(dt=-0.1)
    with pytest.raises(ValueError, match="outside the corridor"):
        sim.check_start(corridor, [0.3, 1.0, 0.0])
    obst = R.worlds.corridor_with_obstacle(capacity=CAP)
    with pytest.raises(ValueError, match="inside .* a box"):
        sim.check_start(obst, [2.0, 0.2, 0.0])
    with pytest.raises(ValueError, match="pose must be finite"):
        sim.check_start(corridor, [np.inf, 0.0, 0.0])


def test_collision_is_reported_not_nan(corridor):
    env = sim.Env(sim.Config(horizon=40))
    p = sim.Params(centring_gain=1e-3, centring_damping=0.0)
    st, sig = jax.jit(lambda s, k, x: sim.rollout(env, p, s, k, x))(corridor, jax.random.PRNGKey(0), jnp.array([0.3, 0.0, 1.2]))
    assert bool(st.collided)
    for leaf in jax.tree_util.tree_leaves(sig):
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            assert np.all(np.isfinite(np.asarray(leaf)))


def test_batched_rollouts_match_looped_and_trace_once(corridor):
    env = sim.Env(sim.Config(horizon=15))
    p = sim.Params()
    traces = []

    def f(scene, k, x):  # the scene is an argument: captured as a constant it compiles slowly
        traces.append(1)
        return sim.rollout(env, p, scene, k, x)[1].pose

    poses = jnp.array([[0.3, 0.1, 0.0], [0.5, -0.1, 0.05], [0.4, 0.0, -0.05]])
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    batched = jax.jit(jax.vmap(f, (None, 0, 0)))(corridor, keys, poses)
    one = jax.jit(f)
    looped = np.stack([np.asarray(one(corridor, keys[i], poses[i])) for i in range(3)])
    np.testing.assert_allclose(batched, looped, atol=2e-4)
    assert len(traces) == 2  # one trace for the batch, one for the single robot


def test_rollout_gradient_wrt_centring_gain():
    # a lean capacity (two walls): the gradient of a rollout over the default capacity's six
    # primitive kinds takes XLA about 33 s to compile (8 s with two walls)
    corridor = R.worlds.corridor(8.0, 0.6, floor=None, capacity=R.Capacity(walls=2, boxes=0, cylinders=0, planes=0,
                                                                        spheres=0, quads=0, textures=2))
    env = sim.Env(sim.Config(horizon=30))

    def loss(gain, scene):
        p = sim.Params(centring_gain=gain)
        _, sig = sim.rollout(env, p, scene, jax.random.PRNGKey(0), jnp.array([0.3, 0.12, 0.0]))
        return jnp.mean(sig.pose[:, 1] ** 2)

    f = jax.jit(loss)
    g = float(jax.jit(jax.grad(loss))(2.0, corridor))
    h = 0.05
    fd = float((f(2.0 + h, corridor) - f(2.0 - h, corridor)) / (2 * h))
    assert np.isfinite(g) and g < 0  # more gain, faster centring
    assert abs(g - fd) < 0.15 * abs(fd)


def test_noise_gives_variability(corridor):
    env = sim.Env(sim.Config(horizon=20, noise=True))
    p = sim.Params(image_noise=0.01, actuator_noise=0.05)
    f = jax.jit(jax.vmap(lambda s, k: sim.rollout(env, p, s, k, jnp.array([0.3, 0.0, 0.0]))[0].travelled, (None, 0)))
    d = np.asarray(f(corridor, jax.random.split(jax.random.PRNGKey(0), 4)))
    assert d.std() > 0 and np.all(np.isfinite(d))
