"""The exception tree every part of facadebot raises from.

Errors are named by what the caller should do about them, not by where they happened::

    FacadebotError                  base of everything we raise on purpose
    ├── InputError                  a person must act: fix the file, the config, the argument
    │   ├── ConfigError             a config file is unreadable or breaks a schema rule
    │   └── WorldError              a footprint file is unreadable, empty or unusable
    │       └── TargetSelectionError  the requested target building is missing or ambiguous
    ├── RetryLaterError             transient: a device is not ready, a link is down; retry
    └── GiveUpError                 the operation cannot succeed; retrying will not help

The CLI maps :class:`InputError` to exit code 2 and every other :class:`FacadebotError` to
exit code 1. Boundaries re-raise lower-level exceptions as one of these with ``from err`` so
the original traceback stays attached.
"""

from __future__ import annotations


class FacadebotError(Exception):
    """Base class of every error facadebot raises on purpose."""


class InputError(FacadebotError):
    """Bad input that a person must correct; the message names the input and the problem."""


class ConfigError(InputError):
    """A config file could not be read or violates the schema.

    ``problems`` holds one line per violation, each already prefixed with the file name and
    the key path, e.g. ``robot.toml: planning.d_max_m: must be greater than 0 (got -1)``.
    """

    def __init__(self, problems: list[str]) -> None:
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


class WorldError(InputError):
    """A footprint file cannot be turned into a building world."""


class TargetSelectionError(WorldError):
    """The requested target building does not exist or matches more than one building."""

    def __init__(self, message: str, candidates: list[str]) -> None:
        self.candidates = list(candidates)
        listing = "\n".join(f"  {c}" for c in self.candidates)
        super().__init__(f"{message}\ncandidates:\n{listing}" if listing else message)


class RetryLaterError(FacadebotError):
    """A transient failure (device not ready, link lost); the same call may succeed later."""


class GiveUpError(FacadebotError):
    """A failure that retrying cannot fix (an internal invariant broke, a result is unusable)."""
