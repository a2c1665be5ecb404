"""``holders.step`` written by a process of its own while ``plan`` writes the other files.

OCCT's STEP transfer holds the GIL, and with OCP's import it is 2-5 s of a plan (spot:
4 s), so it runs beside the sheets, the guide and the previews on the second core. The child is ``python -m springcam.export.step_writer PATH`` reading the
pickled ``Holders`` on stdin: a fresh interpreter that imports nothing of the caller's
``__main__`` (multiprocessing's spawn would re-run a user's script without a main guard).

    writer = StepWriter(holders, folder / "holders.step")
    ...                       # everything else
    writer.wait()             # the path, or GeometryError with the child's message
    writer.cancel()           # on every abort path (a no-op once it has finished)
"""

from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

from springcam.errors import GeometryError


class StepWriter:
    """A running STEP export of ``holders`` to ``path`` (see the module docstring)."""

    def __init__(self, holders, path):
        self.path = Path(path)
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "springcam.export.step_writer", str(self.path)],
            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            self._proc.stdin.write(pickle.dumps(holders, protocol=pickle.HIGHEST_PROTOCOL))
            self._proc.stdin.close()
        except BrokenPipeError:  # it died at start-up: wait() reports why
            pass

    def wait(self) -> Path:
        err = self._proc.stderr.read()  # until it exits (it writes little there)
        self._proc.wait()
        self._proc.stderr.close()
        if self._proc.returncode != 0:
            lines = err.decode(errors="replace").strip().splitlines()
            raise GeometryError(f"{self.path.name}: STEP export of the holders failed: "
                                f"{lines[-1] if lines else f'exit {self._proc.returncode}'}")
        return self.path

    def cancel(self) -> None:
        if self._proc.poll() is None:
            self._proc.kill()
        self._proc.wait()
        self._proc.stderr.close()


def _main(argv) -> int:
    from springcam.export.solids import write_holder_step

    holders = pickle.load(sys.stdin.buffer)
    write_holder_step(holders, argv[1])
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv))
