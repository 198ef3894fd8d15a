"""One exception root for the library, with specific subclasses.

Messages say what was expected, what came, and the valid options, e.g.
``unknown object 'botle'; known: bottle, box, hammer, racket, water_bottle``.
"""

from __future__ import annotations

from collections.abc import Iterable


class TorchcatchError(Exception):
    """Root of every error raised on purpose by torchcatch."""


class ConfigError(TorchcatchError, ValueError):
    """A configuration file or override is wrong: unknown key, wrong type, missing file, bad choice."""


class ShapeError(TorchcatchError, ValueError):
    """A tensor or array has the wrong shape."""


class DataError(TorchcatchError, ValueError):
    """Input data is invalid: NaN or infinite values, non-increasing time, too short, and so on."""


class ModelFileError(TorchcatchError):
    """A model file is missing, of another format version, or made for another object or robot."""


class NotFittedError(TorchcatchError, RuntimeError):
    """A model was used before ``fit`` or ``load``."""


class ConvergenceError(TorchcatchError, RuntimeError):
    """An iterative solver did not meet its tolerance or constraints, and the result must not be used."""


class UnknownNameError(TorchcatchError, KeyError):
    """A name (object, robot, hand, option) is not one of the known ones."""

    def __str__(self) -> str:  # KeyError quotes its message; show it plainly.
        return str(self.args[0]) if self.args else ""


def unknown(kind: str, name: object, known: Iterable[str]) -> UnknownNameError:
    """Build the standard error for an unknown name: ``unknown object 'botle'; known: a, b``."""
    return UnknownNameError(f"unknown {kind} {name!r}; known: {', '.join(sorted(known))}")
