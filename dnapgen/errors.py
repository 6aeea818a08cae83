"""Errors that the CLI turns into a one-line message and exit status 2."""

from __future__ import annotations

import contextvars


class DnapgenError(Exception):
    """Bad input or configuration: the message names the problem and the fix."""


class ProfileError(DnapgenError):
    """A profile file is malformed or invalid (the message names the field)."""


class RecordingError(DnapgenError):
    """A recording cannot be read or has no usable trial."""


class PluginError(DnapgenError):
    """A plugin failed to load, register or behave (the message names the plugin)."""


_ON_CLI = contextvars.ContextVar("dnapgen_on_cli", default=False)


def option(cli: str, python: str) -> str:
    """An option as the user spells it where the call came from: ``cli`` (``--force``)
    while the command line runs, ``python`` (``force=True``) from the Python API, so a
    message names the fix in the user's own terms."""
    return cli if _ON_CLI.get() else python


def on_cli():
    """Mark the current context as the command line (returns the token to reset)."""
    return _ON_CLI.set(True)
