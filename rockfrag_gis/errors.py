"""Exceptions raised by rockfrag_gis.

Every error subclasses :class:`RockfragError` *and* the builtin it matches, so
callers may catch either (``except rockfrag_gis.RockfragError`` or
``except ValueError``), in the spirit of rasterio's error hierarchy.
Messages name the offending key (config key, layer, feature id, parameter)
and what is allowed.
"""

from __future__ import annotations

import difflib
from typing import Sequence


class RockfragError(Exception):
    """Base class of every error raised by rockfrag_gis."""


class ParameterError(RockfragError, ValueError):
    """A model parameter (block, substrate, profile, release, options) is invalid."""


class ConfigError(RockfragError, ValueError):
    """A pipeline config (TOML) is invalid: unknown, missing or out-of-range keys.

    ``problems`` holds every problem found, so all are reported at once.
    """

    def __init__(self, message: str, problems: list[str] | None = None):
        super().__init__(message)
        self.problems = list(problems) if problems else [message]


class InputDataError(RockfragError, ValueError):
    """A GIS input (raster, vector, table) is missing, unreadable or inconsistent."""


class CRSError(InputDataError):
    """A layer has no CRS, or a CRS that cannot be used (e.g. geographic DEM)."""


class SimulationError(RockfragError, ArithmeticError):
    """The simulation reached a non-finite state.

    Carries ``seed`` and ``run_index`` so the run can be replayed.
    """

    def __init__(self, message: str, seed: int | None = None, run_index: int | None = None):
        super().__init__(message)
        self.seed = seed
        self.run_index = run_index


class OutputError(RockfragError, OSError):
    """An output cannot be written (exists, not writable, disk full)."""


class ResourceError(RockfragError, MemoryError):
    """A run or a simulation would need more memory than the machine has; the message names the key or argument."""


class SaturationWarning(UserWarning):
    """A statistic reached the top of its histogram: its percentiles there are the top, not measured."""


class FinesWarning(UserWarning):
    """Most of the released mass ended as fines: the blocks disintegrated, the few pieces left carry the statistics."""


def suggest(name: str, allowed: Sequence[str]) -> str:
    """A ' (did you mean ...?)' hint for a near-miss categorical name, or ''."""
    close = difflib.get_close_matches(str(name), list(allowed), n=1, cutoff=0.5)
    return f" (did you mean {close[0]!r}?)" if close else ""
