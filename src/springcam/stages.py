"""Stage timer shared by every layer of the flow (geometry → cam → export → machine).

It sits at the bottom, beside ``errors`` and ``tol``, so a stage can time its steps without
importing ``pipeline``, which imports every stage.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field

Reporter = Callable[[str, str], None]  # (event: "start" | "end", stage name)


@dataclass
class Stages:
    """Stage timer; ``timings_s`` is what plan.json and ``--json`` report."""

    reporter: Reporter | None = None
    timings_s: dict[str, float] = field(default_factory=dict)

    @contextmanager
    def stage(self, name: str):
        if self.reporter:
            self.reporter("start", name)
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings_s[name] = round(self.timings_s.get(name, 0.0) + time.perf_counter() - t0, 4)
            if self.reporter:
                self.reporter("end", name)
