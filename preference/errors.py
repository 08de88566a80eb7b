"""Errors of the preference package (one hierarchy, BoTorch ``exceptions/errors.py`` style).

Callers (CLI, server routes) catch :class:`PreferenceError` and map the subclasses to their
own messages or HTTP status codes; nothing here knows about HTTP. The input errors also
subclass :class:`ValueError` so plain Python callers can catch them the usual way.
"""
from __future__ import annotations


class PreferenceError(Exception):
    """Base class of every error raised by :mod:`preference`."""


class InvalidParameterError(PreferenceError, ValueError):
    """A navigation parameter w is malformed: wrong shape, NaN/inf, or outside Table I."""


class InvalidPreferenceError(PreferenceError, ValueError):
    """A preference cannot be used: winner equals loser, or winners and losers don't match."""


class ConfigError(PreferenceError, ValueError):
    """A :class:`~preference.optimizer.PreferenceConfig` value is out of its valid range."""


class StateError(PreferenceError, ValueError):
    """A state dict is missing keys, has the wrong version, or does not fit this model."""


class NotReadyError(PreferenceError, RuntimeError):
    """The call needs data that is not there yet (e.g. ``advance()`` with no preference)."""
