"""One fixed colour per estimator, shared by every report and plot (``compare``, ``bench``).

Colours come from matplotlib's ``tab10`` in the registry's order, so an estimator keeps its
colour whatever subset of estimators a figure shows; names outside the registry get grey.
"""

from diacube.app.registry import ESTIMATORS

TAB10 = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
)
"""matplotlib's tab10 colours, hex."""
OTHER = "#444444"
"""Colour of a name outside the registry."""

ESTIMATOR_COLORS: dict[str, str] = {
    name: TAB10[i % len(TAB10)] for i, name in enumerate(ESTIMATORS)
}
"""Estimator name -> colour (hex)."""


def estimator_color(name: str) -> str:
    """The colour of estimator ``name`` (:data:`ESTIMATOR_COLORS`, else :data:`OTHER`)."""
    return ESTIMATOR_COLORS.get(name, OTHER)
