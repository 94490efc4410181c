"""Image-motion accuracy and speed against OpenCV on the same frames, in one run.

Run: ``diffnav bench flow`` (``--json``, ``--quick``). Global 0.7 px shifts (and 2 px on
rings) of smooth random periodic textures (moved exactly by an FFT phase shift) at 250x1 (panoramic ring), 64x48, 320x240 and 640x480:
end-point error (px) and time per frame of ``diffnav.flow.i2a_translation`` (iterated
I2A with separable Lanczos warps, sums over ~5000 sampled pixels) / ``i2a_ring`` (64
frames per call) and of OpenCV's Farneback, DIS (ultrafast, medium) and pyramidal
Lucas-Kanade (200 points), each OpenCV method on one frame pair at a time. Then dense
flow on rendered frames with varied depth (a peering camera before a field of textured
cylinders and a textured floor, true flow ``focal * baseline / depth``, 8x8 patches):
``diffnav.flow_translation`` (with and without its 3x3 median; one frame, and per frame of
a batch of 64) and ``flow_field`` against DIS medium and ultrafast, all timed in
interleaved windows. Ratios are against DIS ultrafast measured in the same run.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from ._timing import _time_interleaved


def _texture(shape, seed, sigma=2.0):
    """Periodic smooth random texture (white noise low-passed by a Gaussian of ``sigma`` px
    in the Fourier domain), so that ``_shift`` moves it exactly, with no seam at the border."""
    rng = np.random.default_rng(seed)
    H, W = shape
    ky = np.fft.fftfreq(H)[:, None]
    kx = np.fft.fftfreq(W)[None, :]
    g = np.exp(-2 * (np.pi * sigma) ** 2 * (kx**2 + ky**2))
    img = np.real(np.fft.ifft2(np.fft.fft2(rng.random((H, W))) * g))
    return ((img - img.min()) / (img.max() - img.min())).astype(np.float32)


def _shift(img, dx, dy=0.0):
    """Exact band-limited shift (periodic) of a 2-D image: pattern moves by (dx, dy)."""
    H, W = img.shape
    ky = np.fft.fftfreq(H)[:, None]
    kx = np.fft.fftfreq(W)[None, :]
    return np.real(np.fft.ifft2(np.fft.fft2(img) * np.exp(-2j * np.pi * (kx * dx + ky * dy)))).astype(np.float32)


def _opencv_methods():
    import cv2

    def farneback(a, b):
        return cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 3, 15, 3, 5, 1.2, 0)

    def dis(preset):
        d = cv2.DISOpticalFlow_create(preset)
        return lambda a, b: d.calc(a, b, None)

    def lk(a, b):
        pts = cv2.goodFeaturesToTrack(a, 200, 0.01, 3)
        if pts is None:
            raise RuntimeError("no features")
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(a, b, pts, None)
        ok = st[:, 0] == 1
        return (nxt - pts)[ok, 0]

    return {"farneback": farneback, "dis_ultrafast": dis(cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST),
            "dis_medium": dis(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM), "lucas_kanade": lk}


def _global_error(method, out, true):
    if method == "lucas_kanade":
        est = np.median(out, axis=0)
    else:
        m = 8 if min(out.shape[:2]) > 32 else 0
        core = out[m:out.shape[0] - m or None, m:out.shape[1] - m or None]
        est = np.median(core.reshape(-1, 2), axis=0)
    if not np.all(np.isfinite(est)):
        raise RuntimeError("NaN flow")
    return float(np.hypot(*(est - np.asarray(true))))


def run(quick: bool = False) -> dict:
    import jax
    import jax.numpy as jnp

    import diffnav as dn

    B = 64
    rows = []
    sizes = [(1, 250), (48, 64), (240, 320)] + ([] if quick else [(480, 640)])
    for H, W in sizes:
        for true_dx in ((0.7, 2.0) if H == 1 else (0.7,)):
            frames0 = [_texture((max(H, 8), W), s)[:H] if H > 1 else None for s in range(B)]
            if H == 1:
                rings0 = [np.asarray(dn.blur_ring(jnp.asarray(np.random.default_rng(s).random(W), jnp.float32), 2.5)) for s in range(B)]
                rings1 = [np.asarray(dn.shift_ring(jnp.asarray(r), true_dx)) for r in rings0]
                a0, a1 = jnp.asarray(np.stack(rings0)), jnp.asarray(np.stack(rings1))
                fn = jax.jit(jax.vmap(lambda a, b: dn.i2a_ring(a, b, iterations=3, levels=2).value))
                est = np.asarray(fn(a0, a1))
                err = float(np.mean(np.abs(est - true_dx)))
                cv0 = [(r[None, :] * 255).astype(np.uint8) for r in rings0]
                cv1 = [(r[None, :] * 255).astype(np.uint8) for r in rings1]
                true = (true_dx, 0.0)
            else:
                f1 = [_shift(f, true_dx) for f in frames0]
                a0, a1 = jnp.asarray(np.stack(frames0)), jnp.asarray(np.stack(f1))
                # global translation: i2a_translation on a grid of about 5000 sampled pixels,
                # frames processed a few at a time (each frame's passes then stay in cache)
                stride = max(1, round(math.sqrt(H * W / 4800)))
                bs = B if H * W < 10_000 else 4  # (a batch size dividing B: a remainder costs a second body)
                one = lambda ab, st=stride: dn.vision.i2a_translation(ab[0], ab[1], iterations=2, stride=st).value  # noqa: E731
                fn = jax.jit(lambda a, b, one=one, bs=bs: jax.lax.map(one, (a, b), batch_size=bs))
                est = np.asarray(fn(a0, a1))
                err = float(np.mean(np.hypot(est[:, 0] - true_dx, est[:, 1])))
                cv0 = [(f * 255).astype(np.uint8) for f in frames0]
                cv1 = [(f * 255).astype(np.uint8) for f in f1]
                true = (true_dx, 0.0)
            # fresh OpenCV objects per size: DIS keeps state from the sizes it saw before
            # (after 64x48 frames it ran 20x slower, and more accurately, on 320x240)
            methods = _opencv_methods()
            timers = {"diffnav": lambda fn=fn, a0=a0, a1=a1: fn(a0, a1).block_until_ready()}
            row = dict(size=f"{W}x{H}", shift=true_dx, diffnav=dict(epe=err))
            if H > 1:
                row["diffnav"]["stride"] = stride
            for name, m in methods.items():
                try:
                    errs = [_global_error(name, m(cv0[i], cv1[i]), true) for i in range(4)]
                    row[name] = dict(epe=float(np.mean(errs)))
                    timers[name] = lambda m=m: m(cv0[0], cv1[0])
                except Exception as exc:  # OpenCV's dense methods fail on thin images
                    row[name] = dict(error=f"{type(exc).__name__}: {str(exc).splitlines()[0][:80]}")
            times = _time_interleaved(timers, rounds=1 if quick else 3)
            for name, t in times.items():
                row[name]["s_per_frame"] = t / (B if name == "diffnav" else 1)
            dt = row["diffnav"]["s_per_frame"]
            ok = [v for k, v in row.items() if isinstance(v, dict) and "epe" in v and k != "diffnav"]
            row["best_opencv_epe"] = min((v["epe"] for v in ok), default=None)
            du = row.get("dis_ultrafast", {})
            row["time_ratio_vs_dis_ultrafast"] = dt / du["s_per_frame"] if "s_per_frame" in du else None
            rows.append(row)
            print(_fmt(row), file=sys.stderr, flush=True)
    dense = _dense(quick)
    print(_fmt_dense(dense), file=sys.stderr, flush=True)
    return dict(global_shift=rows, dense=dense)


def _dense(quick):
    import cv2
    import jax
    import jax.numpy as jnp

    import diffnav as dn
    import rendering as R

    W, H = (160, 120) if quick else (320, 240)
    cam = R.Pinhole(width=W, height=H, fov=math.radians(70))
    # a textured floor: with the default plain floor three quarters of the evaluated points
    # see no texture at all, where no method can measure motion
    scene = R.worlds.obstacle_field(12, seed=4, extent=(0.4, 3.0, -1.2, 1.2), clear=((0.0, 0.0, 0.35),),
                                    floor=R.textures.noise(0.03, seed=99))
    b = 0.004
    r0 = R.render(scene, cam, jnp.array([0.0, 0.0, 0.0]))
    r1 = R.render(scene, cam, jnp.array([0.0, b, 0.0]))
    f0, f1 = np.asarray(r0.intensity), np.asarray(r1.intensity)
    true_u = float(cam.focal) * b / np.asarray(r0.depth)
    patch, stride = 8, 8
    cx, cy = dn.vision.patch_centers(H, W, patch, stride)
    xi, yi = np.round(cx).astype(int), np.round(cy).astype(int)
    tu = true_u[np.ix_(yi, xi)]
    mask = np.isfinite(tu) & (np.asarray(r0.depth)[np.ix_(yi, xi)] < 50)
    out = dict(size=f"{W}x{H}", points=int(mask.sum()))
    ours = {"diffnav": lambda a, c: dn.flow_translation(a, c, patch=patch, stride=stride).value,
            "diffnav_raw": lambda a, c: dn.flow_translation(a, c, patch=patch, stride=stride, post=None).value,
            "diffnav_flow_field": lambda a, c: dn.flow_field(a, c, patch=patch, stride=stride, iterations=3, levels=2).value}
    A, C = jnp.asarray(f0), jnp.asarray(f1)
    B = 16 if quick else 64
    AA, CC = jnp.broadcast_to(A, (B,) + A.shape), jnp.broadcast_to(C, (B,) + C.shape)
    timers = {}
    for name, f in ours.items():
        fn = jax.jit(f)
        est = np.asarray(fn(A, C))
        epe = float(np.mean(np.hypot(est[..., 0] - tu, est[..., 1])[mask]))
        out[name] = dict(epe=epe)
        timers[name] = lambda fn=fn: fn(A, C).block_until_ready()
    # the same frame pair batched (lax.map in fours): time per frame of a batch, as for global motion
    batched = jax.jit(lambda x, y: jax.lax.map(lambda ac: ours["diffnav"](*ac), (x, y), batch_size=4))
    batched(AA, CC).block_until_ready()
    timers["diffnav_batched"] = lambda: batched(AA, CC).block_until_ready()
    a, c = (f0 * 255).astype(np.uint8), (f1 * 255).astype(np.uint8)
    for name, preset in (("dis_medium", cv2.DISOPTICAL_FLOW_PRESET_MEDIUM), ("dis_ultrafast", cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST)):
        d = cv2.DISOpticalFlow_create(preset)
        fl = d.calc(a, c, None)
        e = np.hypot(fl[yi][:, xi, 0] - tu, fl[yi][:, xi, 1])[mask]
        out[name] = dict(epe=float(np.mean(e)))
        timers[name] = lambda d=d: d.calc(a, c, None)
    times = _time_interleaved(timers, rounds=2 if quick else 4)
    for name, t in times.items():
        if name == "diffnav_batched":
            out["diffnav"]["s_per_frame_batched"] = t / B
        else:
            out[name]["s_per_frame"] = t
    du = out["dis_ultrafast"]["s_per_frame"]
    out["time_ratio_vs_dis_ultrafast"] = out["diffnav"]["s_per_frame"] / du
    out["batched_time_ratio_vs_dis_ultrafast"] = out["diffnav"]["s_per_frame_batched"] / du
    return out


def _fmt(row):
    parts = [f"{row['size']:>8s} shift {row['shift']:.1f} px  diffnav epe {row['diffnav']['epe']:.4f} "
             f"{row['diffnav']['s_per_frame'] * 1e3:8.3f} ms/frame"]
    for k in ("farneback", "dis_ultrafast", "dis_medium", "lucas_kanade"):
        v = row[k]
        parts.append(f"{k} " + (f"{v['epe']:.4f} {v['s_per_frame'] * 1e3:.3f} ms" if "epe" in v else "FAILED"))
    r = row["time_ratio_vs_dis_ultrafast"]
    parts.append(f"time ratio vs DIS ultrafast {r:.2f}" if r is not None else "")
    return " | ".join(parts)


def _fmt_dense(d):
    def ms(k):
        return d[k]["s_per_frame"] * 1e3

    return (f"dense {d['size']} ({d['points']} points): diffnav flow_translation epe {d['diffnav']['epe']:.3f} px "
            f"{ms('diffnav'):.3f} ms (batched {d['diffnav']['s_per_frame_batched'] * 1e3:.3f} ms/frame) | "
            f"raw (no median) {d['diffnav_raw']['epe']:.3f} px {ms('diffnav_raw'):.3f} ms | "
            f"flow_field {d['diffnav_flow_field']['epe']:.3f} px {ms('diffnav_flow_field'):.1f} ms | "
            f"DIS medium {d['dis_medium']['epe']:.3f} px {ms('dis_medium'):.3f} ms | "
            f"DIS ultrafast {d['dis_ultrafast']['epe']:.3f} px {ms('dis_ultrafast'):.3f} ms | "
            f"time ratio vs DIS ultrafast {d['time_ratio_vs_dis_ultrafast']:.2f} (batched {d['batched_time_ratio_vs_dis_ultrafast']:.2f})")


def main(argv=None) -> int:
    from ._cli import bench_main

    return bench_main("flow", __doc__, run, argv)


if __name__ == "__main__":
    sys.exit(main())
