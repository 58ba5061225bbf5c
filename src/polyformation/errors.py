"""Exceptions raised by the library. The CLI turns each into one line on stderr and exit code 2."""

from __future__ import annotations


class PolyformError(Exception):
    """Base class of every error the library raises on purpose."""


class InputError(PolyformError, ValueError):
    """Bad input: a malformed scenario, an invalid parameter, a bad positions file."""


class UnstableError(PolyformError):
    """The requested parameters make the dynamics of at least one chain unstable."""
