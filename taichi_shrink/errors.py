"""Exceptions a user can act on. The CLI prints their message on one line and exits 2."""

from __future__ import annotations


class TaichiShrinkError(Exception):
    """Base class: an error whose message says what is wrong and what is allowed."""


class ParameterError(TaichiShrinkError, ValueError):
    """A parameter has the wrong type, is out of range, or is unknown."""


class InputFileError(TaichiShrinkError):
    """An input file (seeds, config, run file) is missing, unreadable or malformed."""


class NewerFormatError(InputFileError):
    """A run file of a format version newer than this package reads: made by a newer
    taichi-shrink. Never overwritten (a sweep stops instead of redoing it)."""


class OutputPathError(TaichiShrinkError):
    """An output path cannot be written."""


class NumericalInstabilityError(TaichiShrinkError, FloatingPointError):
    """The integration blew up (non-finite values or runaway displacements)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM (a batch system's time limit, ``kill``), raised by the command line where
    the command is, so that it ends as after Ctrl-C: run files and pictures written
    atomically or not at all, a movie closed with its frames so far, checkpoints kept."""
