"""diffnav.batching.sharded_map: vmap over a batch split across CPU devices, in chunks."""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rendering as R
from diffnav import batching

_TWO_DEVICES = r"""
import jax
jax.config.update("jax_num_cpu_devices", 2)
jax.config.update("jax_numpy_rank_promotion", "raise")
import jax.numpy as jnp, numpy as np
import rendering as R
from diffnav import batching
assert len(jax.devices()) == 2
sc = R.worlds.obstacle_field(5, seed=3, extent=(0.4, 2.0, -1.0, 1.0), clear=((0.0, 0.0, 0.3),))
cam = R.Pinhole(width=16, height=12)
poses = jnp.asarray(np.random.default_rng(0).uniform(-0.2, 0.2, (7, 3)), jnp.float32)  # 7: padded to 8
img = lambda p, s, c: R.render(s, c, p).intensity
want = jax.vmap(img, (0, None, None))(poses, sc, cam)
got = jax.jit(batching.sharded_map(img, chunk=2))(poses, sc, cam)
assert got.shape == want.shape, (got.shape, want.shape)
print("value", float(jnp.max(jnp.abs(got - want))))
# the gradient through the padding, shard_map and lax.map, on a cheap function (a render's
# gradient through them takes minutes to compile)
fun = lambda p, w: jnp.sin(p * w).sum() * jnp.cos(p[0])
loss = lambda f: lambda q, w: jnp.sum(f(q, w) ** 2)
w = jnp.array([1.0, 2.0, 0.5])
gw = jax.jit(jax.grad(loss(jax.vmap(fun, (0, None)))))(poses, w)
gg = jax.jit(jax.grad(loss(batching.sharded_map(fun, chunk=2))))(poses, w)
print("grad", float(jnp.max(jnp.abs(gg - gw)) / jnp.max(jnp.abs(gw))))
"""


_TASK_ON_DEVICES = r"""
import jax
jax.config.update("jax_num_cpu_devices", 4)
import jax.numpy as jnp, numpy as np
import tasks
from diffnav import robot as rb
from diffnav.robot import params as P
from tasks.base import _shared_params
assert len(jax.devices()) == 4
t = tasks.get("centring")
setup, p = t.setup(horizon=12)
p = P.as_arrays(p)
key = jax.random.PRNGKey(0)
w, s = t.batch(key, 3, setup)  # 3 robots over 4 devices: padded
keys = jax.random.split(key, 3)
sharded = t.simulate(setup, p, w, s, key)
plain = jax.jit(jax.vmap(_shared_params, (0, None, None)))((w.scenes, keys, jnp.asarray(s)), setup, p)
print("value", float(jnp.max(jnp.abs(sharded.pose - plain.pose))))
# tuning's gradient, through the sharded rollouts, against the unsharded one
g1 = jax.jit(jax.grad(t.objective(setup, w, s, key)))(p)
g0 = jax.jit(jax.grad(lambda q: t.loss(rb.Bundle({**jax.vmap(_shared_params, (0, None, None))(
    (w.scenes, keys, jnp.asarray(s)), setup, q), "world": w.info, "params": q}))))(p)
a, b = P.flatten(g1)["centring.gain"], P.flatten(g0)["centring.gain"]
print("grad", float(abs(a - b) / max(abs(b), 1e-12)))
"""


@pytest.mark.slow  # 10-20 s: the default run's 10-minute budget
def test_task_rollouts_and_their_gradient_sharded_over_four_cpu_devices():
    """Rollouts of a task and tuning's gradient, the robots split over four CPU devices,
    equal the unsharded run to float32's round-off as a closed loop carries it (3 robots:
    padded to 4; measured: poses 1.7e-5 m apart after 12 steps, the gain's gradient 2.2e-4
    relative: XLA fuses one robot a device differently from three at once)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, "-c", _TASK_ON_DEVICES], capture_output=True, text=True, cwd=root,
                         check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    vals = dict(line.split() for line in out.stdout.strip().splitlines())
    assert float(vals["value"]) < 1e-4
    assert float(vals["grad"]) < 2e-3


def test_sharded_map_on_two_cpu_devices():
    """In a fresh process with two CPU devices (JAX reads the setting once): the sharded,
    chunked map of a render equals vmap (a batch of 7 padded to 8), and so does the gradient
    of a sharded map."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, "-c", _TWO_DEVICES], capture_output=True, text=True, cwd=root, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    vals = dict(line.split() for line in out.stdout.strip().splitlines())
    assert float(vals["value"]) < 1e-5
    assert float(vals["grad"]) < 1e-4


def test_sharded_map_on_one_device_is_vmap_and_checks_input():
    sc = R.worlds.corridor(length=10.0)
    cam = R.Ring(n_units=30)
    poses = jnp.array([[1.0, 0.0, 0.0], [2.0, 0.05, 0.3], [3.0, -0.05, -0.2]])
    img = lambda p, s, c: R.render(s, c, p).intensity  # noqa: E731
    np.testing.assert_allclose(np.asarray(batching.sharded_map(img)(poses, sc, cam)),
                               np.asarray(jax.vmap(img, (0, None, None))(poses, sc, cam)), atol=1e-6)
    with pytest.raises(ValueError, match="chunk"):
        batching.sharded_map(img, chunk=0)
    with pytest.raises(ValueError, match="leading"):
        batching.sharded_map(img)((poses, jnp.zeros(2)), sc, cam)
