"""Errors that the CLI turns into a one-line message and exit status 2."""

from __future__ import annotations


class DnapgenError(Exception):
    """Bad input or configuration: the message names the problem and the fix."""


class ProfileError(DnapgenError):
    """A profile file is malformed or invalid (the message names the field)."""


class RecordingError(DnapgenError):
    """A recording cannot be read or has no usable trial."""


class PluginError(DnapgenError):
    """A plugin failed to load, register or behave (the message names the plugin)."""
