"""The atheris process of one fuzz target: ``python -m flightsvc.lab.fuzz.worker TARGET
[--instrument=PKG,...] [libFuzzer flags] [corpus dirs]`` (what
:func:`flightsvc.lab.fuzz.campaign.run_target` starts).

The code under test (``mav_bridge``, pymavlink's generated dialect) and the harnesses are imported
inside :func:`atheris.instrument_imports`, so libFuzzer sees their branch coverage; nothing of it
may be imported before (this module and the packages above it import nothing else).
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Sequence

INSTRUMENTED = ("mav_bridge", "flightsvc.lab.fuzz")
"""Packages whose coverage guides the fuzzer by default (the harness's own branches mirror the
input's structure, which helps the fuzzer build programs). ``--instrument=a,b`` replaces them
(``pymavlink`` adds the generated decoder: ~6 s more start-up)."""


def main(argv: Sequence[str] | None = None) -> None:
    """Run atheris on the target named by ``argv[1]``; never returns (libFuzzer exits)."""
    import atheris

    args = list(sys.argv if argv is None else argv)
    if len(args) < 2:
        raise SystemExit("usage: python -m flightsvc.lab.fuzz.worker TARGET [libFuzzer args]")
    packages = list(INSTRUMENTED)
    for flag in [a for a in args[2:] if a.startswith("--instrument=")]:
        packages = [p for p in flag.split("=", 1)[1].split(",") if p]
        args.remove(flag)
    with atheris.instrument_imports(include=packages):
        from flightsvc.lab.fuzz.mavlink import TARGETS
    if args[1] not in TARGETS:
        raise SystemExit(f"unknown target {args[1]!r} (known: {', '.join(TARGETS)})")
    # the code under test logs what it refuses; a fuzzer's millions of inputs must not reach a handler
    logging.getLogger("mav_bridge").setLevel(logging.CRITICAL)
    atheris.Setup([args[0], *args[2:]], TARGETS[args[1]])
    atheris.Fuzz()


if __name__ == "__main__":
    main()
