"""One row of benchmark output: a measured figure, its unit, and the target it is held to."""

from dataclasses import dataclass


@dataclass(frozen=True)
class BenchRow:
    """A measured figure.

    Attributes:
        bench: benchmark module ('sim', 'reader', 'smoother', ...).
        name: what was measured ('simulate_1h_no_images_s').
        value: the measured value.
        unit: its unit ('s', 'msg/s', 'MiB', 'ratio', 'deg', 'ppm').
        kind: 'speed', 'memory' or 'accuracy' (reported apart).
        target: the target value, or None when the row is informative only.
        comparison: how value is held to target: '<=' or '>='.
        note: free text (scenario, log length, alternative compared).
    """

    bench: str
    name: str
    value: float
    unit: str
    kind: str = "speed"
    target: float | None = None
    comparison: str = "<="
    note: str = ""

    @property
    def passed(self) -> bool | None:
        """Whether the target is met (None without a target)."""
        if self.target is None:
            return None
        return self.value <= self.target if self.comparison == "<=" else self.value >= self.target
