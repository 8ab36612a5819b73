"""Typed errors. The core raises these; the CLI turns them into one line and a non-zero exit."""

from __future__ import annotations

__all__ = ["InputError", "PaintcamError", "ProfileError", "ResourceError"]


class PaintcamError(Exception):
    """Base of every error that is the user's to fix. ``str(err)`` is the one line to show."""

    exit_code = 2


class InputError(PaintcamError):
    """A file or an option is wrong: the message names it and says what is wrong."""


class ProfileError(PaintcamError):
    """A spray profile is unknown, malformed, or asked for outside its calibrated range."""


class ResourceError(PaintcamError):
    """The job would not fit this machine (memory); the message says what to lower."""

    exit_code = 3
