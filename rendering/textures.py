"""Surface textures and their footprint-filtered (anti-aliased) evaluation.

Every surface has 2-D texture coordinates ``(u, v)`` in metres (see ``scene.py`` for how
each primitive defines them). Procedural textures are sums of at most ``K`` sinusoids

    I(u, v, t) = mean + contrast * sum_k a_k cos(2 pi (k_u (u - c t) + k_v v) + phi_k)

(``c`` is the texture's phase velocity along ``u`` in m/s, so a grating can move as in the
bee experiments). Filtering a sinusoid with a Gaussian pixel footprint of covariance
``Sigma`` (in texture metres^2) multiplies it by ``exp(-2 pi^2 k^T Sigma k)``: the images are
exactly anti-aliased and smooth in pose, camera and texture parameters. Square waves and
checkerboards are their Fourier series truncated to ``K`` terms; band-limited noise is ``K``
sinusoids of wavelengths ``period`` to ``4 period`` on a golden-angle spiral of directions,
turned by an angle and given phases drawn from its seed. Image textures (photographs) are stored as a stack of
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

from ._cpu import cos_cycles, take
from .checks import check_finite, check_int, check_positive, pytree_dataclass, safe_sqrt, to_device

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


#: photographs of surfaces shipped inside scikit-image's wheel (512 x 512, grey): no download
PHOTOGRAPHS = ("brick", "grass", "gravel")


def photograph(name: str, *, size: float | tuple[float, float] = 0.5, contrast: float = 1.0, mean: float = 0.5,
               velocity: float = 0.0) -> TextureSpec:
    """A real photograph of a surface (``PHOTOGRAPHS``: ``"brick"``, ``"grass"``,
    ``"gravel"``) as an ``image`` texture, one copy per ``size`` metres (a number: square).

    The photographs come with scikit-image (``pip install "diffnav[photos]"``), which ships
    them in its wheel. Their RMS contrast on a corridor robot's ring is 0.03-0.07 (0.5-1 m
    tiles), against 0.1-0.3 for the procedural textures: what they test is texture of low
    contrast and natural (1/f) spectrum. A scene using one needs ``Capacity(images=...)``.
    """
    if name not in PHOTOGRAPHS:
        raise ValueError(f"photograph name must be one of {list(PHOTOGRAPHS)}, got {name!r}")
    du, dv = (size, size) if np.ndim(size) == 0 else size
    check_positive("photograph size", du)
    check_positive("photograph size", dv)
    try:
        import skimage.data
    except ImportError:  # pragma: no cover - depends on the installation
        raise ImportError('photograph textures need scikit-image: pip install "diffnav[photos]"') from None
    arr = getattr(skimage.data, name)().astype(np.float32) / 255.0
    return image(arr, size=(float(du), float(dv)), contrast=contrast, mean=mean, velocity=velocity)


@pytree_dataclass
class Textures:
    """The texture table of a scene (capacity ``T`` rows, ``K`` sinusoids each).

    All fields are traced leaves, so texture parameters can be differentiated and batched.
    ``kind`` (T,) int32 indexes ``KINDS``; ``seed`` (T,) is each noise texture's seed
    (informational: the numbers it drew are in ``noise``); ``noise`` (T, 3) holds uniform random numbers
    from each noise texture's seed (rotation as a fraction of a turn, and the phase coefficients
    c1, c2 of its sinusoids: phase_j = c1 j + c2 j^2 cycles); ``atlas``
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
    T = capacity  # (the sinusoids per texture, components, are constants of each kind)
    f = lambda: np.zeros(T, np.float32)  # noqa: E731
    kind, mean, contrast, period = np.zeros(T, np.int32), f(), f(), np.ones(T, np.float32)
    orient, phase, vel = f(), f(), f()
    seed = np.zeros(T, np.int32)
    nz = np.zeros((T, 3), np.float32)
    img_idx = np.zeros(T, np.int32)
    img_size = np.ones((T, 2), np.float32)
    atlas_size = image_size if images > 0 else 1
    atlas = np.zeros((max(images, 1), len(BLUR_LEVELS), atlas_size, atlas_size), np.float32)
    j = 0
    for i, s in enumerate(specs):
        kind[i], mean[i], contrast[i], period[i] = KIND_ID[s.kind], s.mean, s.contrast, s.period
        orient[i], phase[i], vel[i], seed[i] = s.orientation, s.phase, s.velocity, s.seed
        nz[i] = np.random.default_rng(s.seed).random(3)
        if s.kind == "image":
            atlas[j] = _blur_stack(s.image, image_size)
            img_idx[i], img_size[i] = j, s.size
            j += 1
    arrs = (kind, mean, contrast, period, orient, phase, vel, seed, nz, img_idx, img_size, atlas)
    return Textures(*(to_device(a) for a in arrs))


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


# Every procedural texture is a sum of K sinusoids whose wave vectors, in the pattern's own
# frame (a along ``orientation``, b across it) and in units of 1 / period, are constants of
# its kind; a texture only adds its period (a scale), a rotation, and phases that are a
# quadratic in the component index: phase_j = c0 + c1 j + c2 j^2 (cycles). Shading then
# looks up nine numbers per ray (not four per sinusoid), and chooses each sinusoid's
# constants among the kinds with two or three selects.
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


def _kind_constants(components: int):
    """NumPy (K,) arrays ``(ka, kb, amp)`` per kind id (1..4): each sinusoid's wave vector in
    the pattern frame (units of 1 / period) and amplitude."""
    K = components
    j = np.arange(K, dtype=np.float64)
    # sine: one sinusoid of the base frequency
    sine = (np.ones(K), np.zeros(K), np.where(j == 0, 1.0, 0.0))
    # square wave: odd harmonics n = 1, 3, 5, ...; sq(x) = 4/pi sum sin(n x)/n
    n = 2.0 * j + 1.0
    square = (n, np.zeros(K), 4.0 / (math.pi * n))
    # checkerboard: sq(x) sq(y) = sum_{n,m} 8/(pi^2 n m) [cos(nx - my) - cos(nx + my)]
    M = max(int(math.isqrt(K // 2)), 1)
    idx = np.arange(K)
    pair = idx // 2
    cn, cm = 2.0 * (pair // M % M) + 1.0, 2.0 * (pair % M) + 1.0
    csign = np.where(idx % 2 == 0, -1.0, 1.0)  # -m for even (difference term), +m for odd
    ch_amp = np.where(idx < 2 * M * M, np.where(idx % 2 == 0, 1.0, -1.0) * 8.0 / (math.pi**2 * cn * cm), 0.0)
    checker = (cn, csign * cm, ch_amp)
    # noise: K sinusoids with |k| spread evenly over [1/4, 1] and directions on a golden-angle
    # spiral (each texture turns the whole set by an angle drawn from its seed); equal
    # amplitudes for an intensity standard deviation of 1/6
    r = 0.25 + 0.75 * (j + 0.5) / K
    ang = 2.0 * math.pi * _GOLDEN * j
    noise = (r * np.cos(ang), r * np.sin(ang), np.full(K, math.sqrt(2.0 / K) / 6.0))
    return {1: sine, 2: square, 3: checker, 4: noise}


def _texture_rows(tex: Textures):
    """The numbers shading looks up per ray, each (T,): scale 1/period (cycles/m), cos and
    sin of the pattern's rotation, phase coefficients c0, c1, c2 (cycles), velocity, mean,
    contrast. Differentiable in the texture parameters."""
    kind = tex.kind
    phc = tex.phase * (1.0 / (2.0 * math.pi))
    is_sq, is_ch, is_nz = kind == KIND_ID["square"], kind == KIND_ID["checker"], kind == KIND_ID["noise"]
    rot = tex.orientation + jnp.where(is_nz, 2.0 * math.pi * tex.noise[:, 0], 0.0)
    zero = jnp.zeros_like(phc)
    c0 = jnp.where(is_sq, phc - 0.25, jnp.where(is_ch, zero, phc))
    c1 = jnp.where(is_sq, 2.0 * phc, jnp.where(is_nz, tex.noise[:, 1], zero))
    c2 = jnp.where(is_nz, tex.noise[:, 2], zero)
    return (1.0 / tex.period, jnp.cos(rot), jnp.sin(rot), c0, c1, c2, tex.velocity, tex.mean, tex.contrast)


def fourier_table(tex: Textures, components: int):
    """The explicit sinusoids of every texture: wave vectors (T, K, 2) in cycles/m along
    ``(u, v)``, amplitudes (T, K) and phases (T, K) in rad, so that a procedural texture is
    ``mean + contrast * sum_k amp cos(2 pi k . (u - c t, v) + phase)`` before filtering.
    ``shade`` evaluates the same sum without building this table."""
    K = components
    consts = _kind_constants(K)
    scale, cr, sr, c0, c1, c2 = _texture_rows(tex)[:6]
    kind = tex.kind[:, None]
    shape = (tex.kind.shape[0], K)

    def pick(i):
        out = jnp.zeros(shape, jnp.float32)
        for k, c in consts.items():
            out = jnp.where(kind == k, jnp.asarray(c[i], jnp.float32)[None], out)
        return out

    ka, kb, amp = pick(0), pick(1), pick(2)
    sc, cr, sr = scale[:, None], cr[:, None], sr[:, None]
    ku, kv = sc * (ka * cr - kb * sr), sc * (ka * sr + kb * cr)
    j = jnp.arange(K, dtype=jnp.float32)[None]
    ph = 2.0 * math.pi * (c0[:, None] + c1[:, None] * j + c2[:, None] * j * j)
    return jnp.stack([ku, kv], axis=-1), amp, ph


def shade(tex: Textures, tex_id, u, v, cov, t, *, components: int, has_images: bool):
    """Footprint-filtered intensity at texture coordinates.

    ``tex_id``, ``u``, ``v``: (...) arrays; ``cov``: 3 arrays (...), the footprint covariance
    ``(s_uu, s_uv, s_vv)`` in m^2; ``t``: time in s. Returns intensity (...).
    """
    K = components
    consts = _kind_constants(K)
    sine, square, checker, noise = consts[1], consts[2], consts[3], consts[4]
    scale, cr, sr, c0, c1, c2, vel, mean, contrast = (take(a, tex_id, select_max=64) for a in _texture_rows(tex))
    kind = take(tex.kind, tex_id, select_max=64)
    is_sq, is_ch, is_nz = kind == KIND_ID["square"], kind == KIND_ID["checker"], kind == KIND_ID["noise"]
    uu = u - vel * t
    # coordinates along the pattern's axes (in base periods) and the footprint covariance
    # there, times -2 pi^2 (a sinusoid of wave vector k is filtered by exp(-2 pi^2 k' S k))
    A = scale * (cr * uu + sr * v)
    B = scale * (cr * v - sr * uu)
    cuu, cuv, cvv = cov
    s2 = -2.0 * math.pi**2 * scale * scale
    cc, ss, cs = cr * cr, sr * sr, cr * sr
    Saa = s2 * (cc * cuu + 2.0 * cs * cuv + ss * cvv)
    Sbb = s2 * (ss * cuu - 2.0 * cs * cuv + cc * cvv)
    Sab2 = 2.0 * s2 * ((cc - ss) * cuv + cs * (cvv - cuu))
    acc = jnp.zeros_like(A)
    for j in range(K):  # unrolled: one fused loop over the rays
        # the kind's constants (sine shares square's wave vectors; its other amplitudes are 0)
        ka = jnp.where(is_nz, noise[0][j], jnp.where(is_ch, checker[0][j], square[0][j]))
        kb = jnp.where(is_nz, noise[1][j], jnp.where(is_ch, checker[1][j], 0.0))
        amp = jnp.where(is_nz, noise[2][j], jnp.where(is_ch, checker[2][j],
                                                      jnp.where(is_sq, square[2][j], sine[2][j])))
        arg = ka * A + kb * B + (c0 + c1 * float(j) + c2 * float(j * j))
        quad = ka * (ka * Saa + kb * Sab2) + kb * kb * Sbb
        acc = acc + amp * jnp.exp(quad) * cos_cycles(arg)
    procedural = (kind >= KIND_ID["sine"]) & (kind <= KIND_ID["noise"])
    out = mean + jnp.where(procedural, contrast, 0.0) * acc
    if has_images:
        img = _sample_image(tex, tex_id, uu, v, cov)
        out = jnp.where(kind == KIND_ID["image"], mean + contrast * (img - 0.5), out)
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

