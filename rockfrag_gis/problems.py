"""Collecting every problem of the inputs instead of stopping at the first.

:func:`rockfrag_gis.pipeline.preparation.prepare` reads every input (DEM,
sources, fall lines, land cover, substrate table) and builds the fall-line
profiles. Rather than stopping at the first reader that fails, it records each
failure in a :class:`ProblemCollector` and goes on with the inputs that do not
depend on the failed one; at the end it raises one :class:`InputValidationError`
whose ``problems`` lists every problem found, each prefixed with the config key
of the input it concerns (``inputs.fall_lines: ... feature id=3 ...``).

It sits at the bottom of the package with :mod:`rockfrag_gis.errors`: it
imports nothing else of rockfrag_gis. The case -> error -> test matrix is in
``docs/errors.md``.
"""

from __future__ import annotations

from typing import Any, Callable

from .errors import CRSError, InputDataError, RockfragError

__all__ = ["InputValidationError", "InputValidationCRSError", "ProblemCollector", "problems_of", "SKIPPED_LINE",
           "LINE_NOTE"]


class InputValidationError(InputDataError):
    """One or more inputs of a pipeline run are unusable; ``problems`` lists every one.

    :func:`check_inputs` also reports output-location problems in it, so
    ``rockfrag check`` lists everything that would stop a run in one place.

    Attributes
    ----------
    problems : list of str
        One line per problem, each naming the config key and the file, layer,
        feature id or class concerned, what was found and what is allowed.
    errors : list of Exception
        The reader exceptions the problems came from (for callers that need
        their type, e.g. ``any(isinstance(e, CRSError) for e in err.errors)``).
    not_checked : list of str
        Checks that could not run because an input they need failed (e.g. the
        fall lines cannot be sampled without a readable DEM).
    """

    def __init__(self, problems: list[str], errors: list[BaseException] | None = None,
                 not_checked: list[str] | None = None, what: str = "the inputs"):
        self.problems = list(problems)
        self.errors = list(errors or [])
        self.not_checked = list(not_checked or [])
        n = len(self.problems)
        head = f"{n} problem{'s' if n != 1 else ''} in {what}:"
        lines = [head] + [f"  - {p}" for p in self.problems]
        if self.not_checked:
            lines.append("  (not checked until these are fixed: " + "; ".join(self.not_checked) + ")")
        super().__init__("\n".join(lines))


class InputValidationCRSError(InputValidationError, CRSError):
    """An :class:`InputValidationError` where at least one problem is a missing or unusable CRS.

    It is also a :class:`~rockfrag_gis.errors.CRSError`, so ``except CRSError``
    still catches a DEM or layer without a usable CRS when other problems are
    reported alongside it.
    """


def problems_of(exc: BaseException) -> list[str]:
    """The individual problems an exception reports.

    Readers that check a whole layer or table raise one exception for all
    of its problems: :class:`~rockfrag_gis.pipeline.io.vectors.LayerError` and
    :class:`~rockfrag_gis.errors.ConfigError` carry ``.problems``; the substrate
    table reader lists them as ``"\\n  - "`` lines under a heading. Anything else
    is one problem, its message on one line.
    """
    probs = getattr(exc, "problems", None)
    if probs:
        return [str(p) for p in probs]
    text = str(exc) or type(exc).__name__
    if "\n  - " in text:
        return [line.strip()[2:] for line in text.splitlines()[1:] if line.strip().startswith("- ")]
    return [" ".join(text.split())]


class ProblemCollector:
    """Collects problems while reading inputs, instead of stopping at the first.

    Each problem is stored as ``"<key>: <message>"`` where ``key`` is the config
    key of the input (``inputs.dem``), so the user knows which file to open.
    """

    def __init__(self):
        self.problems: list[str] = []
        self.errors: list[BaseException] = []
        self.not_checked: list[str] = []

    def __bool__(self) -> bool:
        return bool(self.problems)

    def add(self, key: str, exc_or_message) -> None:
        """Record a problem: an exception (each of its problems) or a message."""
        if isinstance(exc_or_message, BaseException):
            self.errors.append(exc_or_message)
            items = problems_of(exc_or_message)
        else:
            items = [str(exc_or_message)]
        for item in items:
            self.problems.append(f"{key}: {item}" if key else item)

    def attempt(self, key: str, fn: Callable[..., Any], *args, **kwargs):
        """``fn(*args, **kwargs)``, or None after recording its input error under ``key``.

        Only input problems are caught (:class:`~rockfrag_gis.errors.InputDataError`,
        :class:`~rockfrag_gis.errors.ConfigError` and the other
        :class:`~rockfrag_gis.errors.RockfragError`): a bug stays a traceback.
        """
        try:
            return fn(*args, **kwargs)
        except RockfragError as exc:
            self.add(key, exc)
            return None

    def skip(self, what: str) -> None:
        """Note a check that cannot run because an input it needs failed."""
        self.not_checked.append(what)

    def error(self, what: str = "the inputs") -> InputValidationError:
        """The error to raise: CRS-flavoured when any recorded error is a CRS problem."""
        cls = InputValidationCRSError if any(isinstance(e, CRSError) for e in self.errors) else InputValidationError
        return cls(self.problems, self.errors, self.not_checked, what=what)

    def raise_if_any(self, what: str = "the inputs") -> None:
        if self.problems:
            raise self.error(what)


#: ``extra`` of the log record of a skipped fall line: the command line lists the skipped lines
#: itself at the end, so its log handler drops these (they would show each line twice).
SKIPPED_LINE = {"rockfrag_skipped_line": True}

#: ``extra`` of the log record of a finished fall line's note (FinesWarning, SaturationWarning):
#: the command line prints them at the end, after the run's summary line, as warnings.
LINE_NOTE = {"rockfrag_line_note": True}
