"""Surface textures and their footprint-filtered (anti-aliased) evaluation.

Every surface has 2-D texture coordinates ``(u, v)`` in metres (see ``scene.py`` for how
each primitive defines them). Procedural textures are sums of at most ``K`` sinusoids

    I(u, v, t) = mean + contrast * sum_k a_k cos(2 pi (k_u (u - c t) + k_v v) + phi_k)

(``c`` is the texture's phase velocity along ``u`` in m/s, so a grating can move as in the
bee experiments). Filtering a sinusoid with a Gaussian pixel footprint of covariance
``Sigma`` (in texture metres^2) multiplies it by ``exp(-2 pi^2 k^T Sigma k)``: the images are
exactly anti-aliased and smooth in pose, camera and texture parameters. Square waves and
checkerboards are their Fourier series truncated to ``K`` terms; band-limited noise is ``K``
random sinusoids drawn from a seed. Image textures (photographs) are stored as a stack of
Gaussian-blurred copies and sampled bilinearly at the blur matching the footprint.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ._util import check_finite, check_int, check_positive, cos_cycles, pytree_dataclass, safe_sqrt, take

KINDS = ("constant", "sine", "square", "checker", "noise", "image")
KIND_ID = {name: i for i, name in enumerate(KINDS)}
BLUR_LEVELS = (0.0, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0)  # texel sigmas of the image stack


@dataclasses.dataclass(frozen=True)
class TextureSpec:
    """A texture described by plain Python values (validated at construction).

    ``period`` (m) is the grating period, the checker square pair size, or for noise the
    shortest wavelength present (noise wavelengths span ``period`` to ``4 * period``).
    ``orientation`` (rad) rotates the pattern's wave vector from the ``u`` axis towards
    ``v``: 0 gives stripes across ``u`` (vertical bars on a wall), ``pi/2`` stripes along
    ``u`` (axial stripes). ``velocity`` (m/s) moves the pattern along ``+u``.
    """

    kind: str
    period: float = 0.1
    orientation: float = 0.0
    contrast: float = 1.0
    mean: float = 0.5
    phase: float = 0.0
    velocity: float = 0.0
    seed: int = 0
    image: np.ndarray | None = dataclasses.field(default=None, compare=False, repr=False)
    size: tuple[float, float] = (1.0, 1.0)
    source: str = ""  # file an image texture was read from (for MJCF export)

    def __post_init__(self):
        if self.kind not in KIND_ID:
            raise ValueError(f"texture kind must be one of {KINDS}, got {self.kind!r}")
        check_positive("texture period", self.period)
        check_positive("texture contrast", self.contrast, allow_zero=True)
        for name in ("orientation", "mean", "phase", "velocity"):
            check_finite(f"texture {name}", getattr(self, name))
        check_int("texture seed", self.seed)
        if self.kind == "image":
            if self.image is None:
                raise ValueError("an image texture needs image= (a 2-D array in [0, 1])")
            check_positive("image texture size[0]", self.size[0])
            check_positive("image texture size[1]", self.size[1])

    @property
    def key(self):
        """Hashable identity used to share one table row between equal textures."""
        img = None if self.image is None else id(self.image)
        return (self.kind, self.period, self.orientation, self.contrast, self.mean,
                self.phase, self.velocity, self.seed, img, tuple(self.size))


def constant(value: float = 0.5) -> TextureSpec:
    """A uniform surface of intensity ``value`` (textureless: no image motion)."""
    return TextureSpec("constant", mean=value, contrast=0.0)


def sine_grating(period: float, *, orientation: float = 0.0, contrast: float = 1.0,
                 mean: float = 0.5, phase: float = 0.0, velocity: float = 0.0) -> TextureSpec:
    """Sinusoidal grating of ``period`` metres; intensity ``mean +/- contrast/2``."""
    return TextureSpec("sine", period, orientation, contrast * 0.5, mean, phase, velocity)


def square_grating(period: float, *, orientation: float = 0.0, contrast: float = 1.0,
                   mean: float = 0.5, phase: float = 0.0, velocity: float = 0.0) -> TextureSpec:
    """Square-wave grating (black and white bars), anti-aliased by its Fourier series."""
    return TextureSpec("square", period, orientation, contrast * 0.5, mean, phase, velocity)


def axial_stripes(period: float, *, contrast: float = 1.0, mean: float = 0.5) -> TextureSpec:
    """Stripes running along ``u`` (the direction of travel on a corridor wall).

    They give no image motion to a robot moving along the wall (the bee odometer control).
    """
    return square_grating(period, orientation=math.pi / 2, contrast=contrast, mean=mean)


def checkerboard(period: float, *, orientation: float = 0.0, contrast: float = 1.0,
                 mean: float = 0.5, velocity: float = 0.0) -> TextureSpec:
    """Checkerboard whose squares are ``period / 2`` on a side."""
    return TextureSpec("checker", period, orientation, contrast * 0.5, mean, 0.0, velocity)


def noise(period: float, *, seed: int = 0, contrast: float = 1.0, mean: float = 0.5,
          velocity: float = 0.0) -> TextureSpec:
    """Band-limited isotropic noise, wavelengths ``period`` to ``4 * period`` (seeded).

    With ``contrast=1`` the intensity standard deviation is about 1/6.
    """
    return TextureSpec("noise", period, 0.0, contrast, mean, 0.0, velocity, seed)


def image(source: str | os.PathLike | np.ndarray, *, size: tuple[float, float] = (1.0, 1.0),
          contrast: float = 1.0, mean: float = 0.5, velocity: float = 0.0) -> TextureSpec:
    """A photograph tiled over the surface, one copy per ``size = (du, dv)`` metres.

    ``source`` is a file read with OpenCV (any format it reads, converted to grey) or a
    2-D array of values in [0, 1]. Intensity is ``mean + contrast * (pixel - 0.5)``.
    """
    if isinstance(source, np.ndarray):
        arr = np.asarray(source, dtype=np.float32)
        if arr.ndim != 2 or arr.size == 0:
            raise ValueError(f"image texture array must be 2-D and non-empty, got shape {arr.shape}")
        check_finite("image texture pixels", arr)
    else:
        import cv2

        path = os.fspath(source)
        raw = cv2.imread(path, cv2.IMREAD_GRAYSCALE) if os.path.isfile(path) else None
        if raw is None:
            raise ValueError(f"image texture file {path!r} could not be read (missing or not an image)")
        arr = raw.astype(np.float32) / 255.0
    src = "" if isinstance(source, np.ndarray) else os.fspath(source)
    return TextureSpec("image", 1.0, 0.0, contrast, mean, 0.0, velocity, 0, arr,
                       (float(size[0]), float(size[1])), src)


@pytree_dataclass
class Textures:
    """The texture table of a scene (capacity ``T`` rows, ``K`` sinusoids each).

    All fields are traced leaves, so texture parameters can be differentiated and batched.
    ``kind`` (T,) int32 indexes ``KINDS``; ``seed`` (T,) is each noise texture's seed
    (informational: the numbers it drew are in ``noise``); ``noise`` (T, K, 3) holds uniform random numbers
    (radius fraction, angle, phase) from each noise texture's seed; ``atlas``
    (I, L, H, W) holds the blurred copies of the image textures, ``image_index`` (T,)
    the atlas row of each image texture and ``image_size`` (T, 2) its tile size in metres.
    """

    kind: jax.Array
    mean: jax.Array
    contrast: jax.Array
    period: jax.Array
    orientation: jax.Array
    phase: jax.Array
    velocity: jax.Array
    seed: jax.Array
    noise: jax.Array
    image_index: jax.Array
    image_size: jax.Array
    atlas: jax.Array


def _blur_stack(img: np.ndarray, size: int) -> np.ndarray:
    """Resize to ``size`` x ``size`` and blur circularly (tiles wrap) at each level."""
    import cv2

    img = cv2.resize(img.astype(np.float32), (size, size), interpolation=cv2.INTER_AREA)
    spec = np.fft.fft2(img)
    f = np.fft.fftfreq(size)
    f2 = f[:, None] ** 2 + f[None, :] ** 2
    out = [np.real(np.fft.ifft2(spec * np.exp(-2 * math.pi**2 * s * s * f2))) for s in BLUR_LEVELS]
    return np.stack(out).astype(np.float32)


def build_table(specs: Sequence[TextureSpec], *, capacity: int, components: int,
                images: int, image_size: int) -> Textures:
    """Pack ``specs`` into a ``Textures`` table padded to ``capacity`` rows."""
    if len(specs) > capacity:
        raise ValueError(f"capacity.textures is {capacity} but the scene uses {len(specs)} textures")
    n_img = sum(s.kind == "image" for s in specs)
    if n_img > images:
        raise ValueError(f"capacity.images is {images} but the scene uses {n_img} image textures")
    T, K = capacity, components
    f = lambda: np.zeros(T, np.float32)  # noqa: E731
    kind, mean, contrast, period = np.zeros(T, np.int32), f(), f(), np.ones(T, np.float32)
    orient, phase, vel = f(), f(), f()
    seed = np.zeros(T, np.int32)
    nz = np.zeros((T, K, 3), np.float32)
    img_idx = np.zeros(T, np.int32)
    img_size = np.ones((T, 2), np.float32)
    atlas_size = image_size if images > 0 else 1
    atlas = np.zeros((max(images, 1), len(BLUR_LEVELS), atlas_size, atlas_size), np.float32)
    j = 0
    for i, s in enumerate(specs):
        kind[i], mean[i], contrast[i], period[i] = KIND_ID[s.kind], s.mean, s.contrast, s.period
        orient[i], phase[i], vel[i], seed[i] = s.orientation, s.phase, s.velocity, s.seed
        nz[i] = np.random.default_rng(s.seed).random((K, 3))
        if s.kind == "image":
            atlas[j] = _blur_stack(s.image, image_size)
            img_idx[i], img_size[i] = j, s.size
            j += 1
    arrs = (kind, mean, contrast, period, orient, phase, vel, seed, nz, img_idx, img_size, atlas)
    return Textures(*(jnp.asarray(a) for a in arrs))


def spec_of(tex: Textures, i: int) -> TextureSpec:
    """The ``TextureSpec`` of table row ``i`` (needs concrete values; images from the atlas)."""
    g = lambda a: np.asarray(a)[i]  # noqa: E731
    kind = KINDS[int(g(tex.kind))]
    img = None
    if kind == "image":
        img = np.asarray(tex.atlas)[int(g(tex.image_index)), 0]
    return TextureSpec(kind, float(g(tex.period)), float(g(tex.orientation)), float(g(tex.contrast)),
                       float(g(tex.mean)), float(g(tex.phase)), float(g(tex.velocity)),
                       int(g(tex.seed)), img, tuple(float(x) for x in g(tex.image_size)))


def fourier_table(tex: Textures, components: int):
    """Wave vectors (T, K, 2) in cycles/m, amplitudes (T, K) and phases (T, K)."""
    K = components
    kind = tex.kind[:, None]
    base = 1.0 / tex.period[:, None]
    ca, sa = jnp.cos(tex.orientation)[:, None], jnp.sin(tex.orientation)[:, None]
    j = jnp.arange(K, dtype=jnp.float32)[None, :]

    # sine: one component
    sine_amp = jnp.where(j == 0, 1.0, 0.0)
    # square wave: odd harmonics n = 1, 3, 5, ...; sq(x) = 4/pi sum sin(n x)/n
    n = 2.0 * j + 1.0
    sq_amp = 4.0 / (math.pi * n)
    sq_ph = n * tex.phase[:, None] - math.pi / 2
    # checkerboard: sq(x) sq(y) = sum_{n,m} 8/(pi^2 n m) [cos(nx - my) - cos(nx + my)]
    M = max(int(math.isqrt(K // 2)), 1)
    idx = np.arange(K)
    pair = idx // 2
    cn = 2.0 * (pair // M % M) + 1.0
    cm = 2.0 * (pair % M) + 1.0
    csign = np.where(idx % 2 == 0, -1.0, 1.0)  # -m for even (difference term), +m for odd
    valid_c = idx < 2 * M * M
    ch_amp = np.where(valid_c, np.where(idx % 2 == 0, 1.0, -1.0) * 8.0 / (math.pi**2 * cn * cm), 0.0)
    # noise: K random sinusoids, |k| in [1/(4 period), 1/period]
    r = (0.25 + 0.75 * tex.noise[..., 0]) * base
    ang = 2 * math.pi * tex.noise[..., 1]
    nz_amp = jnp.full((1, K), math.sqrt(2.0 / K) / 6.0)
    nz_ph = 2 * math.pi * tex.noise[..., 2]

    # wave vectors in the pattern's own frame (a along orientation, b perpendicular);
    # where-chains rather than jnp.select (which adds a reduction and its own loops)
    shape = (base.shape[0], K)
    ka = _by_kind(kind, {1: base, 2: n * base, 3: cn[None] * base, 4: r * jnp.cos(ang)}, shape)
    kb = _by_kind(kind, {3: (csign * cm)[None] * base, 4: r * jnp.sin(ang)}, shape)
    amp = _by_kind(kind, {1: sine_amp, 2: sq_amp, 3: jnp.asarray(ch_amp, jnp.float32)[None], 4: nz_amp}, shape)
    ph = _by_kind(kind, {1: tex.phase[:, None], 2: sq_ph, 4: nz_ph}, shape)
    ku = ka * ca - kb * sa
    kv = ka * sa + kb * ca
    return jnp.stack([ku, kv], axis=-1), amp, ph


def _by_kind(kind, values: dict, shape):
    """``values[kind]`` per row (0 for kinds not listed), broadcast to ``shape``."""
    out = jnp.zeros(shape, jnp.float32)
    for k, val in values.items():
        out = jnp.where(kind == k, jnp.broadcast_to(val, shape), out)
    return out


def shade(tex: Textures, table, tex_id, u, v, cov, t, *, components: int, has_images: bool):
    """Footprint-filtered intensity at texture coordinates.

    ``tex_id``, ``u``, ``v``: (...) arrays; ``cov``: 3 arrays (...), the footprint covariance
    ``(s_uu, s_uv, s_vv)`` in m^2; ``t``: time in s. Returns intensity (...).
    """
    kvec, amp, ph = table
    ph_cycles = ph * (1 / (2 * math.pi))
    uu = u - take(tex.velocity, tex_id) * t
    cuu, cuv, cvv = cov
    s = jnp.zeros_like(uu)
    def component(j, s):
        ku, kv = take(kvec[:, j, 0], tex_id), take(kvec[:, j, 1], tex_id)
        arg = ku * uu + kv * v + take(ph_cycles[:, j], tex_id)  # cycles
        quad = ku * ku * cuu + 2 * ku * kv * cuv + kv * kv * cvv
        return s + take(amp[:, j], tex_id) * jnp.exp(-2 * math.pi**2 * quad) * cos_cycles(arg)

    # fully unrolled: with the texture tables indexed by selects the whole sum fuses into one
    # loop over the rays (2x faster than a rolled loop; compile stays under 1 s)
    s = jax.lax.fori_loop(0, components, component, s, unroll=True)
    out = take(tex.mean, tex_id) + take(tex.contrast, tex_id) * s
    if has_images:
        img = _sample_image(tex, tex_id, uu, v, cov)
        out = jnp.where(take(tex.kind, tex_id) == KIND_ID["image"],
                        take(tex.mean, tex_id) + take(tex.contrast, tex_id) * (img - 0.5), out)
    return out


def _sample_image(tex: Textures, tex_id, u, v, cov):
    """Bilinear sample of the blur level matching the footprint (linear between levels)."""
    _, L, H, W = tex.atlas.shape
    size = take(tex.image_size, tex_id)
    x = u / size[..., 0] * W
    y = v / size[..., 1] * H
    # footprint sigma in texels along the wider axis
    s2 = jnp.maximum(cov[0] * (W / size[..., 0]) ** 2, cov[2] * (H / size[..., 1]) ** 2)
    sig = safe_sqrt(s2)
    lvl = jnp.where(sig < 1.0, sig, 1.0 + jnp.log2(jnp.maximum(sig, 1.0)))
    lvl = jnp.clip(lvl, 0.0, L - 1.0)
    l0 = jnp.floor(lvl).astype(jnp.int32)
    l1 = jnp.minimum(l0 + 1, L - 1)
    fl = lvl - l0
    img = take(tex.image_index, tex_id)
    x0f, y0f = jnp.floor(x), jnp.floor(y)
    fx, fy = x - x0f, y - y0f
    x0 = jnp.mod(x0f.astype(jnp.int32), W)
    y0 = jnp.mod(y0f.astype(jnp.int32), H)
    x1, y1 = jnp.mod(x0 + 1, W), jnp.mod(y0 + 1, H)
    # row 0 of the stored image is the top: v grows upwards
    yr0, yr1 = H - 1 - y0, H - 1 - y1

    def bil(level):
        a = tex.atlas[img, level, yr0, x0]
        b = tex.atlas[img, level, yr0, x1]
        c = tex.atlas[img, level, yr1, x0]
        d = tex.atlas[img, level, yr1, x1]
        return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy

    return bil(l0) * (1 - fl) + bil(l1) * fl

