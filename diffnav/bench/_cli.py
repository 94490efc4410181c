"""The command line shared by the benchmark scripts: ``--json`` and ``--quick``."""

from __future__ import annotations

import json


def bench_main(name: str, doc: str, run, argv=None, *, summary=None, options=None) -> int:
    """Parse ``--json``/``--quick``, call ``run(quick=...)``, print JSON or ``summary(res)``.

    Progress lines go to stderr as each benchmark runs; with ``--json`` stdout is JSON only.
    ``options``: more arguments, ``{"--flag": add_argument keywords}``, passed to ``run``.
    """
    from diffnav.cli._common import Parser  # errors in one line, exit status 2

    ap = Parser(prog=f"diffnav bench {name}", description=doc.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print the results as JSON on stdout")
    ap.add_argument("--quick", action="store_true", help="fewer sizes, shorter timing")
    for flag, kw in (options or {}).items():
        ap.add_argument(flag, **kw)
    a = ap.parse_args(argv)
    extra = {flag.lstrip("-").replace("-", "_"): getattr(a, flag.lstrip("-").replace("-", "_")) for flag in options or {}}
    res = run(quick=a.quick, **extra)
    if a.json:
        print(json.dumps(res, indent=2))
    elif summary is not None:
        print(summary(res))
    return 0
