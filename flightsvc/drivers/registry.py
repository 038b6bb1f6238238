"""Drivers by name, found through entry points in group ``flightsvc.drivers`` (pluggy-style).

A third-party package adds a driver without touching this repository::

    [project.entry-points."flightsvc.drivers"]
    mycam = "mycam_flightsvc:DRIVER"      # a flightsvc.drivers.Driver

The built-ins are registered the same way in this project's ``pyproject.toml``;
:data:`BUILTIN_DRIVERS` repeats that table so a source checkout whose installed metadata predates
it still finds them (a test keeps the two equal). Loading is by name, at start-up, and fails
fast: an unknown name lists the installed ones, an entry point that does not load or does not
name a :class:`~flightsvc.drivers.Driver` says which distribution is at fault, and options the
driver does not take are rejected before it is built.
"""

from __future__ import annotations

import importlib
import inspect
from dataclasses import dataclass
from importlib import metadata
from typing import Any

from flightsvc.drivers.base import (
    Driver,
    DriverError,
    DriverNotFoundError,
    DriverOptionError,
    Source,
)

__all__ = ["BUILTIN_DRIVERS", "ENTRY_POINT_GROUP", "driver_names", "get_driver", "load_driver"]

ENTRY_POINT_GROUP = "flightsvc.drivers"

BUILTIN_DRIVERS: dict[str, str] = {
    "dv": "flightsvc.drivers.dv:DRIVER",
    "opencv": "flightsvc.drivers.opencv:DRIVER",
    "replay": "flightsvc.drivers.replay:DRIVER",
    "synthetic": "flightsvc.lab.synthetic_driver:DRIVER",
}
"""The built-in entry points (same as ``[project.entry-points."flightsvc.drivers"]``)."""


@dataclass(frozen=True, slots=True)
class _Found:
    name: str
    value: str
    origin: str


def _discover() -> dict[str, list[_Found]]:
    found: dict[str, list[_Found]] = {}
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        dist = getattr(ep, "dist", None)
        origin = f"distribution {dist.name!r}" if dist is not None else "an installed distribution"
        found.setdefault(ep.name, []).append(_Found(ep.name, ep.value, origin))
    for name, value in BUILTIN_DRIVERS.items():
        entries = found.setdefault(name, [])
        if all(e.value != value for e in entries):
            entries.append(_Found(name, value, "flightsvc (built-in)"))
    return found


def driver_names() -> tuple[str, ...]:
    """Names of every installed driver, sorted (nothing is imported)."""
    return tuple(sorted(_discover()))


def _load_object(found: _Found) -> Any:
    module_name, _, attr = found.value.partition(":")
    try:
        obj: Any = importlib.import_module(module_name.strip())
        for part in attr.strip().split(".") if attr.strip() else ():
            obj = getattr(obj, part)
    except Exception as exc:  # a plugin's import error, whatever it is, is a driver error
        raise DriverError(found.name, f"entry point {found.value!r} from {found.origin} does not "
                                      f"load: {type(exc).__name__}: {exc}") from exc
    return obj


def get_driver(name: str) -> Driver:
    """The :class:`Driver` registered under ``name`` (imports its module)."""
    found = _discover()
    entries = found.get(name)
    if not entries:
        raise DriverNotFoundError(name, tuple(sorted(found)))
    values = {e.value for e in entries}
    if len(values) > 1:
        origins = "; ".join(f"{e.value} from {e.origin}" for e in entries)
        raise DriverError(name, f"registered more than once with different targets: {origins}")
    entry = entries[0]
    obj = _load_object(entry)
    if not isinstance(obj, Driver):
        raise DriverError(name, f"entry point {entry.value!r} from {entry.origin} names a "
                                f"{type(obj).__name__}, not a flightsvc.drivers.Driver")
    if obj.name != name:
        raise DriverError(name, f"entry point {entry.value!r} describes driver {obj.name!r}")
    return obj


def _check_options(driver: Driver, options: dict[str, Any]) -> None:
    try:
        params = inspect.signature(driver.factory).parameters
    except (TypeError, ValueError):
        return
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return
    accepted = {n for n, p in params.items()
                if p.kind in (inspect.Parameter.KEYWORD_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)}
    for key in options:
        if key not in accepted:
            raise DriverOptionError(driver.name, key, "not an option of this driver (options: "
                                                      f"{', '.join(sorted(accepted)) or 'none'})")
    required = [n for n, p in params.items()
                if p.default is inspect.Parameter.empty and n in accepted and n not in options]
    if required:
        raise DriverOptionError(driver.name, required[0], "required option missing")


def load_driver(name: str, **options: Any) -> Source:
    """Build (not enter) the source of driver ``name`` with ``options``; fails fast."""
    driver = get_driver(name)
    _check_options(driver, options)
    try:
        return driver.factory(**options)
    except DriverError:
        raise
    except (TypeError, ValueError) as exc:
        raise DriverError(name, f"bad options: {exc}") from exc
