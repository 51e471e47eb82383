"""Paper-style figures of one landing run (Figs. 5-11). The drawing lives in ``companion.reporting.plots``
so that ``sitl fly --plots`` (from SITL truth) and ``companion report --plots`` (from a flight's own logs)
draw the same figures; this module keeps the SITL-side import path."""

from __future__ import annotations

from companion.reporting.plots import DPI, FIGURES, MAX_CLUSTER_PLANS, write_plots

__all__ = ["DPI", "FIGURES", "MAX_CLUSTER_PLANS", "write_plots"]
