"""springcam: turn a 3D mesh into a packable spring, cut it with a laser.

The package is split by stage (see DESIGN.md): ``geometry`` → ``cam`` → ``export`` →
``machine``. Importing ``springcam`` stays light: build123d/OCP, cyipopt and pyserial are
imported only where they are used.
"""

from springcam.errors import (
    GeometryError,
    GrblAlarm,
    GrblError,
    InputError,
    LayoutError,
    MachineError,
    SolverError,
    SpringcamError,
)

__version__ = "0.1.0"

__all__ = [
    "GeometryError",
    "GrblAlarm",
    "GrblError",
    "InputError",
    "LayoutError",
    "MachineError",
    "SolverError",
    "SpringcamError",
    "__version__",
]
