"""Users' own code named on the command line or in a config file as ``package.module:name`` (reward
features, skill policies): one importer, whose failures are one-line ConfigErrors naming the option."""

from __future__ import annotations

import importlib
import os
import sys

from npbrs.errors import ConfigError

__all__ = ["import_object", "one_line"]


def one_line(exc: BaseException) -> str:
    """The exception's message on one line (its type's name when it has none)."""
    return " ".join(str(exc).split()) or type(exc).__name__


def import_object(spec: str, option: str):
    """The object named ``spec = "package.module:name"`` (``name`` may be dotted). The current directory is
    importable, as with ``python -m``, so a user's module beside their data is found by the ``npbrs`` command.

    Raises
    ------
    ConfigError
        ``spec`` is not of that form, the module cannot be imported (with what importing it raised), or it
        has no such attribute; the message names ``option`` and ``spec``.
    """
    module_name, sep, attr = str(spec).partition(":")
    if not sep or not module_name or not attr:
        raise ConfigError(f"{option} {spec!r}: expected package.module:name")
    added = os.getcwd() not in sys.path and "" not in sys.path
    if added:
        sys.path.insert(0, os.getcwd())
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # noqa: BLE001 - whatever importing the user's module raises is the user's
        raise ConfigError(f"{option} {spec!r}: cannot import module {module_name!r} "
                          f"({type(exc).__name__}: {one_line(exc)})") from None
    finally:
        if added:
            sys.path.remove(os.getcwd())
    obj = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ConfigError(f"{option} {spec!r}: module {module_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return obj
