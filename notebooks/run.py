"""Run the notebooks top to bottom (what CI does) and regenerate the README's gallery.

    python notebooks/run.py                      # every notebook, each timed
    python notebooks/run.py 03 08                # those whose names start so
    python notebooks/run.py --figures docs/gallery   # also write the gallery's figures

Each notebook runs in a fresh kernel (nbclient) from the ``notebooks`` folder; the
committed files are never written to (they carry no outputs). A notebook that raises,
or takes longer than ``--limit`` seconds (default 300), fails the run (exit status 1).
With ``--figures DIR``, the image output of every cell tagged ``gallery:NAME`` is written
to ``DIR/NAME.png``.
"""

from __future__ import annotations

import argparse
import base64
import pathlib
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent


def run_one(path: pathlib.Path, *, limit: float, figures: pathlib.Path | None) -> tuple[float, list[str]]:
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(path, as_version=4)
    t0 = time.perf_counter()
    NotebookClient(nb, timeout=int(limit), kernel_name="python3", resources={"metadata": {"path": str(HERE)}}).execute()
    seconds = time.perf_counter() - t0
    written = []
    if figures is not None:
        figures.mkdir(parents=True, exist_ok=True)
        for cell in nb.cells:
            for tag in cell.get("metadata", {}).get("tags", []):
                if not tag.startswith("gallery:"):
                    continue
                pngs = [o["data"]["image/png"] for o in cell.get("outputs", []) if "image/png" in o.get("data", {})]
                if not pngs:
                    raise RuntimeError(f"{path.name}: the cell tagged {tag} shows no image")
                out = figures / f"{tag.split(':', 1)[1]}.png"
                out.write_bytes(base64.b64decode(pngs[-1]))
                written.append(str(out))
    return seconds, written


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("names", nargs="*", help="run only the notebooks whose names start with these")
    ap.add_argument("--figures", type=pathlib.Path, help="write the gallery's figures into this folder")
    ap.add_argument("--limit", type=float, default=300.0, help="seconds a notebook may take (default 300)")
    a = ap.parse_args(argv)
    paths = sorted(HERE.glob("*.ipynb"))
    if a.names:
        paths = [p for p in paths if any(p.name.startswith(n) for n in a.names)]
        if not paths:
            print(f"no notebook starts with {a.names}", file=sys.stderr)
            return 2
    failed = 0
    total = time.perf_counter()
    for p in paths:
        try:
            seconds, written = run_one(p, limit=a.limit, figures=a.figures)
        except Exception as e:  # report every notebook, then fail
            failed += 1
            print(f"FAIL {p.name}: {type(e).__name__}: {str(e).splitlines()[-1] if str(e) else ''}", flush=True)
            continue
        extra = f"  ({len(written)} figures)" if written else ""
        print(f"ok   {p.name:32s} {seconds:6.1f} s{extra}", flush=True)
    print(f"{len(paths) - failed} of {len(paths)} notebooks ran in {time.perf_counter() - total:.0f} s", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
