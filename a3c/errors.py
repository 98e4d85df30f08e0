"""Errors a user can cause, reported as one readable line and a non-zero exit."""

from __future__ import annotations


class UserError(Exception):
    """A mistake in the input (a flag, a file, an address): shown without a traceback."""

    exit_code = 2
