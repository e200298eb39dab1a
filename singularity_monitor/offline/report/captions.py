"""The caption of each plot file replay and validate write (the page shows it under the PNG)."""
from __future__ import annotations

__all__ = ["caption"]

_CAPTIONS = {
    "lambda_min.png": "λmin over time against λ0, the singular region shaded (cf. Fig. 9).",
    "box_scale.png": "The uncertainty box over time: the certified scale s (s ≥ 1: every "
                     "stated error at once is certified), the outcome per tick and the "
                     "ticks inside D.",
    "joint_dlambda.png": "Sensitivity λ'j of λmin to each joint (eq. 11, cf. Fig. 7).",
    "joint_margins.png": "Per joint: the certified radius (solid, a guarantee), the exact "
                         "margin (dash-dotted, with --exact) and the paper's first-order estimate "
                         "γθj (dashed, eq. 9, cf. Fig. 8), log axis; ▼ each joint's smallest "
                         "certified radius away from D.",
    "offsets_joint.png": "The trajectory re-evaluated with constant offsets of 0.5 to 2 × the "
                         "joint bottleneck's bound (cf. Fig. 9); below, each offset's change "
                         "of λmin from the nominal, so curves that coincide above are told "
                         "apart.",
    "offsets_geometry.png": "The same with a constant geometry error on the geometry "
                            "bottleneck (cf. Fig. 13).",
    "exact_ratio.png": "First-order estimate / exact margin per element over the subsampled "
                       "steps, sorted by median; the bottlenecks in red.",
    "bottleneck_margins.png": "Per bottleneck element, on a log axis: the exact margin (the "
                              "truth), the certified radius (a guarantee: never above it), the "
                              "paper's first-order estimate (red dots where it is above the "
                              "exact margin: unsafe) and the stated uncertainty; the ticks "
                              "inside D shaded.",
}


def caption(name: str) -> str:
    if name.startswith("geometry_") and name.endswith(".png"):
        return (f"Geometry error after {name[9:-4]}: sensitivity, and per axis the certified "
                "radius (solid) beside the first-order bound γα (dashed; eq. 14-16, cf. Figs. "
                "10-12).")
    return _CAPTIONS.get(name, name)
