"""One exception family for every stage.

Each message is one line that says what was expected, what was found and what to try;
the CLI prints it in red and exits with code 2, never with a traceback.
"""

from __future__ import annotations


class SpringcamError(Exception):
    """Base class: a problem the user can fix (bad input, infeasible settings, machine state)."""

    exit_code = 2

    def __init__(self, message: str):
        # keep messages to one line whatever the caller passed
        super().__init__(" ".join(str(message).split()))


class InputError(SpringcamError):
    """A file, option or value given by the user cannot be used."""


class GeometryError(SpringcamError):
    """The geometry cannot be processed (open mesh, no valid layering, non-packable spring)."""


class SolverError(SpringcamError):
    """An optimiser stopped without a verified feasible result."""


class LayoutError(SpringcamError):
    """Parts cannot be made or placed (too big for a sheet, gap narrower than the kerf)."""


class PartTooBigError(LayoutError):
    """A part does not fit its sheet; ``scale`` (< 1) is the size factor that would fit it."""

    def __init__(self, message: str, scale: float | None = None):
        super().__init__(message)
        self.scale = scale


class MachineError(SpringcamError):
    """The machine or its connection is not in a state that allows the job."""


class GrblError(MachineError):
    """GRBL answered ``error:N`` to a line."""

    def __init__(self, code: int, message: str):
        self.code = int(code)
        super().__init__(message)


class GrblAlarm(MachineError):
    """GRBL raised ``ALARM:N``."""

    def __init__(self, code: int, message: str):
        self.code = int(code)
        super().__init__(message)
