"""Device drivers by name, for the armband and glasses peers (``--driver NAME --driver-opt KEY=VALUE``).

Each module of this package is one driver. It declares, at top level and *without* importing its device
library (that happens in ``create``, so a missing optional library costs nothing until it is used):

- ``KIND``: ``"armband"``, ``"glasses"`` or ``"hand"`` (the actuator's: ``set_posture``, ``close``; see
  :mod:`peers.actuator`; its ``create`` also gets the peer's ``grasp_map`` and ``safe_grasp``);
- ``NAME``: the name given to ``--driver`` (two kinds may share a name, e.g. ``lsl``);
- ``SUMMARY``: one line shown by ``--driver list``;
- ``EXTRA``: the pip extra that brings its library (``"lsl"``, ``"brainflow"``, ``"pupil"``) or None;
- ``OPTIONS``: ``{name: Option(default, help, parse)}``; a default of :data:`REQUIRED` makes it mandatory;
- ``create(**options) -> driver``: options already parsed and completed with the defaults; returns an
  ``EmgDriver`` / ``GlassesDriver`` (:mod:`sim_sources.replay`).

Drivers may also expose ``connected`` (bool: is the device link up now; the peer reports a lost device in
health and withdraws its presence token while False) and ``counters() -> dict[str, int]`` (rejections,
gaps, reconnects; merged into health).

A third-party driver plugs in with ``--driver MODULE:FACTORY``: ``FACTORY(**options)`` with the
``--driver-opt`` values as strings. A factory that declares a ``replay`` parameter also gets the peer's
replay flags (``--speed``, ``--clock-offset``, ... as a :class:`sim_sources.replay.ReplayParams`): that is
how replay-like drivers (the tests' array recordings) take them.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import pkgutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from peers.runtime.errors import UsageError

KINDS = ("armband", "glasses", "hand")
COMMAND_OF_KIND = {"hand": "actuator"}  # the command whose --driver takes drivers of a kind (default: the kind)


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()


@dataclass(frozen=True)
class Option:
    """One driver option: its default (or REQUIRED), help text, and how to parse the string given."""

    default: Any
    help: str
    parse: Callable[[str], Any] = str


def require(module: str, extra: str | None, driver: str) -> ModuleType:
    """Import a driver's library, or raise a one-line UsageError naming the pip extra that brings it."""
    try:
        return importlib.import_module(module)
    except (ImportError, OSError, RuntimeError) as exc:  # pylsl raises RuntimeError when liblsl is missing
        hint = f"pip install 'gazegrasp[{extra}]'" if extra else f"install {module.split('.')[0]}"
        raise UsageError(f"driver {driver!r} needs {module} ({exc.__class__.__name__}: {exc}); {hint}") from None


def _modules() -> list[ModuleType]:
    found = []
    for info in pkgutil.iter_modules(__path__):
        if not info.name.startswith("_"):
            found.append(importlib.import_module(f"{__name__}.{info.name}"))
    return found


def _named_module(kind: str, name: str) -> ModuleType | None:
    """The driver module whose file is named after the driver (``ability-hand`` -> ``ability_hand.py``), found
    without importing every driver (some import heavy libraries at top level); None if there is none."""
    module_name = name.replace("-", "_")
    if not module_name.isidentifier() or module_name.startswith("_"):
        return None
    if importlib.util.find_spec(f"{__name__}.{module_name}") is None:
        return None
    module = importlib.import_module(f"{__name__}.{module_name}")
    return module if getattr(module, "KIND", None) == kind and getattr(module, "NAME", None) == name else None


def available(kind: str) -> dict[str, ModuleType]:
    """Driver name -> module, for one kind (``armband`` or ``glasses``)."""
    return {m.NAME: m for m in _modules() if getattr(m, "KIND", None) == kind}


def parse_driver_opts(items: Sequence[str] | None) -> dict[str, str]:
    """``["host=10.0.0.5", "channels=1-12"]`` -> dict; UsageError on an item without ``=``."""
    out: dict[str, str] = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--driver-opt expects KEY=VALUE, got {item!r}")
        out[key.strip()] = value.strip()
    return out


def resolve_options(module: ModuleType, given: dict[str, str]) -> dict[str, Any]:
    """Parse the given strings with each option's parser and fill in defaults (UsageError on bad input)."""
    options: dict[str, Option] = module.OPTIONS
    unknown = sorted(set(given) - set(options))
    if unknown:
        raise UsageError(f"driver {module.NAME!r} has no option {', '.join(unknown)} "
                         f"(options: {', '.join(options) or 'none'})")
    out: dict[str, Any] = {}
    for name, opt in options.items():
        if name in given:
            try:
                out[name] = opt.parse(given[name])
            except (TypeError, ValueError) as exc:
                raise UsageError(f"driver {module.NAME!r} option {name}={given[name]!r}: {exc}") from None
        elif opt.default is REQUIRED:
            raise UsageError(f"driver {module.NAME!r} needs --driver-opt {name}=... ({opt.help})")
        else:
            out[name] = opt.default
    return out


def create_driver(kind: str, spec: str, given: dict[str, str], replay: Any = None,
                  context: dict[str, Any] | None = None) -> Any:
    """A driver from a built-in NAME or a ``MODULE:FACTORY`` spec, with ``--driver-opt`` strings (and the
    replay flags for a factory that takes ``replay``; ``context``: keywords the peer gives a built-in driver's
    ``create``, e.g. the actuator's grasp map)."""
    if ":" in spec:
        module_name, _, factory = spec.partition(":")
        try:
            module = importlib.import_module(module_name)
            make = getattr(module, factory)
        except (ImportError, AttributeError) as exc:
            raise UsageError(f"--driver {spec}: {exc}") from None
        if replay is not None and "replay" in inspect.signature(make).parameters:
            return make(replay=replay, **given)
        return make(**given)
    named = _named_module(kind, spec)
    drivers = {spec: named} if named is not None else available(kind)
    if spec not in drivers:
        raise UsageError(f"unknown {kind} driver {spec!r}; choose one of: {', '.join(sorted(drivers))} "
                         f"(or MODULE:FACTORY; 'gazegrasp {COMMAND_OF_KIND.get(kind, kind)} --driver list' shows "
                         "their options)")
    module = drivers[spec]
    return module.create(**resolve_options(module, given), **(context or {}))


def describe(kind: str) -> str:
    """The text of ``gazegrasp KIND --driver list``: each driver, its extra and its options."""
    lines = [f"{kind} drivers (--driver NAME [--driver-opt KEY=VALUE ...]):"]
    for name, module in sorted(available(kind).items()):
        extra = f"  [needs: pip install 'gazegrasp[{module.EXTRA}]']" if module.EXTRA else ""
        lines.append(f"  {name:<12} {module.SUMMARY}{extra}")
        for opt_name, opt in module.OPTIONS.items():
            default = "required" if opt.default is REQUIRED else f"default {opt.default!r}"
            lines.append(f"      {opt_name:<16} {opt.help} ({default})")
    lines.append("  MODULE:FACTORY  a third-party driver: FACTORY(**options) with the --driver-opt strings")
    return "\n".join(lines)
