"""Range from real stereo photographs against OpenCV's block matchers, in one run.

Run: ``diffnav bench stereo`` (``--json``, ``--quick``). The rectified stereo pair with
ground-truth disparity that ships in scikit-image (Middlebury 2014's motorcycle,
500x741, disparities 7-60 px; ``pip install diffnav[photos]``) at full, half and quarter
size (images by area averaging, disparities subsampled and scaled): end-point error
(mean absolute disparity error, px) and the share of pixels off by more than 2 px, over
the pixels with ground truth where each method reports a match (``coverage``: their
share of the pixels with ground truth), and the time per pair (best of 5, compilation
apart), of

- ``diffnav.vision.stereo.disparity`` (census, semi-global aggregation along four
  scanlines, left-right check; its default coarse to fine: half size, then a band of five
  disparities a pixel at full size);
- OpenCV's ``StereoSGBM`` (5x5 blocks, P1 = 8 * 25, P2 = 32 * 25, uniqueness 10,
  left-right check 1 px, speckle filter) and ``StereoBM`` (15x15 blocks), with OpenCV's
  own threads;
- ``diffnav.virtual_peering`` (I2A per 8x8 patch, coarse to fine over as many levels as
  bring the largest disparity to about 2 px on the coarsest: 4, 5 and 6 at quarter, half
  and full size; ``levels`` in the JSON): range from image motion, a patch's motion
  upsampled to its pixels.

Ratios: ``error_ratio``, ``bad2_ratio`` and ``time_ratio`` of ``disparity`` against SGBM
measured in the same run.
"""

from __future__ import annotations

import sys
import time

import numpy as np


def _log(msg):
    print(msg, file=sys.stderr, flush=True)


def _pair(scale: int):
    import cv2
    from skimage import data

    left, right, disp = data.stereo_motorcycle()
    gl = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    gr = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
    if scale > 1:
        size = (gl.shape[1] // scale, gl.shape[0] // scale)
        gl = cv2.resize(gl, size, interpolation=cv2.INTER_AREA)
        gr = cv2.resize(gr, size, interpolation=cv2.INTER_AREA)
        disp = disp[scale // 2::scale, scale // 2::scale][: size[1], : size[0]] / scale
    return gl, gr, disp.astype(np.float32)


def _score(est, valid, gt):
    has = np.isfinite(gt)
    m = has & valid & np.isfinite(est)
    err = np.abs(est[m] - gt[m])
    return dict(mean_error=float(err.mean()) if err.size else float("nan"),
                bad2=float(np.mean(err > 2.0)) if err.size else float("nan"), coverage=float(m.sum() / has.sum()))


def _timed(fn, repeats):
    fn()
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def _case(scale, repeats):
    import cv2
    import jax
    import jax.numpy as jnp

    import diffnav as dn
    from diffnav.vision import stereo

    gl, gr, gt = _pair(scale)
    H, W = gl.shape
    nd = int(np.ceil((np.nanmax(gt[np.isfinite(gt)]) + 2) / 16.0)) * 16  # OpenCV: a multiple of 16
    out = dict(size=[H, W], max_disparity=nd)

    bs = 5
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=nd, blockSize=bs, P1=8 * bs * bs, P2=32 * bs * bs,
                                 uniquenessRatio=10, speckleWindowSize=100, speckleRange=2, disp12MaxDiff=1,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM)
    bm = cv2.StereoBM_create(numDisparities=nd, blockSize=15 if scale == 1 else 9)
    for name, m in (("sgbm", sgbm), ("bm", bm)):
        d = m.compute(gl, gr).astype(np.float32) / 16.0
        t = _timed(lambda m=m: m.compute(gl, gr), repeats)
        out[name] = dict(_score(d, d >= 0, gt), time_s=t)

    L = jnp.asarray(gl, jnp.float32) / 255.0
    R = jnp.asarray(gr, jnp.float32) / 255.0
    f = jax.jit(lambda a, b: stereo.disparity(a, b, max_disparity=nd))
    t0 = time.perf_counter()
    res = jax.block_until_ready(f(L, R))
    compile_s = time.perf_counter() - t0
    t = _timed(lambda: jax.block_until_ready(f(L, R)), repeats)
    out["diffnav"] = dict(_score(np.asarray(res.disparity), np.asarray(res.confidence) > 0, gt), time_s=t,
                          compile_s=compile_s)

    patch = 8
    # levels: the coarsest sees the largest disparity as about 2 px (the pyramid needs 8 px
    # or more on its coarsest level)
    levels = max(1, min(int(np.ceil(np.log2(nd / 2.0))) + 1, int(np.log2(min(H, W) / 8)) + 1))
    vp = jax.jit(lambda v: dn.virtual_peering(v, baseline=1.0, focal=1.0, patch=patch, levels=levels))
    views = jnp.stack([L, R])
    r = jax.block_until_ready(vp(views))
    t = _timed(lambda: jax.block_until_ready(vp(views)), repeats)
    u = np.asarray(r.motion)  # per patch: the left view moved this far right of the right one
    py, px = u.shape
    up = np.repeat(np.repeat(u, patch, 0), patch, 1)
    est = np.full((H, W), np.nan, np.float32)
    est[: py * patch, : px * patch] = up[:H, :W]
    out["virtual_peering"] = dict(_score(est, np.isfinite(est), gt), time_s=t, levels=levels)

    o, s = out["diffnav"], out["sgbm"]
    out.update(error_ratio=o["mean_error"] / s["mean_error"], bad2_ratio=o["bad2"] / s["bad2"],
               time_ratio=o["time_s"] / s["time_s"])
    return out


def run(quick: bool = False) -> dict:
    import cv2
    import jax

    jax.config.update("jax_numpy_rank_promotion", "raise")
    out = dict(opencv_threads=cv2.getNumThreads(), cases={})
    for scale in ((4, 2) if quick else (1, 2, 4)):
        name = {1: "full", 2: "half", 4: "quarter"}[scale]
        c = _case(scale, 2 if quick else 5)
        out["cases"][name] = c
        _log(f"{name} {c['size'][1]}x{c['size'][0]}: " + "; ".join(
            f"{k} {c[k]['mean_error']:.2f} px, {100 * c[k]['bad2']:.1f} % bad, {100 * c[k]['coverage']:.0f} % covered, "
            f"{1e3 * c[k]['time_s']:.0f} ms" for k in ("diffnav", "sgbm", "bm", "virtual_peering")))
    return out


def _summary(res: dict) -> str:
    lines = []
    for name, c in res["cases"].items():
        lines.append(f"{name:8s} {c['size'][1]}x{c['size'][0]}  error {c['diffnav']['mean_error']:.2f} px "
                     f"(SGBM {c['sgbm']['mean_error']:.2f}, ratio {c['error_ratio']:.2f})  bad-2px "
                     f"{100 * c['diffnav']['bad2']:.1f} % (SGBM {100 * c['sgbm']['bad2']:.1f} %)  coverage "
                     f"{100 * c['diffnav']['coverage']:.0f} % (SGBM {100 * c['sgbm']['coverage']:.0f} %)  time ratio "
                     f"{c['time_ratio']:.2f}")
    return "\n".join(lines)


def main(argv=None) -> int:
    from ._cli import bench_main

    return bench_main("stereo", __doc__, run, argv, summary=_summary)


if __name__ == "__main__":
    sys.exit(main())
