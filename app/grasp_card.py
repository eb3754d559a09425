"""A proposed grasp's card: what its score is made of, in the operator's words.

The numbers are the grasp's own (``Grasp.terms``, ``weights``, ``geometry``), as
``graspsplats grasp --json`` prints them, rounded for reading; the score is their weighted
mean, and the card says so.
"""

from __future__ import annotations

from typing import Any

# What each score term measures, as the operator reads it.
TERM_WORDS = {
    "antipodal": "contacts face each other",
    "support": "points between the pads",
    "centring": "object centred in the hand",
    "vertical": "approach from above",
    "purity": "pads on the asked part",
    "clearance": "pads' paths clear of other things",
}


def grasp_card_md(grasp: Any, rank: int) -> str:
    """Markdown of ``grasp`` (a ``grasp.types.Grasp``, ``rank`` in the proposals): its
    score's terms with their weights, and the geometry behind them."""
    lines = [f"**grasp #{rank}**: score {grasp.score:.3f}" + ("" if grasp.antipodal else
             " (not antipodal: the best-aligned contacts)")]  # fmt: skip
    terms, weights = grasp.terms, grasp.weights
    if terms:
        lines += ["", "| term | value | weight |", "|---|---|---|"]
        for k, v in terms.items():
            lines.append(f"| {TERM_WORDS.get(k, k)} | {v:.3f} | {weights.get(k, 0.0):g} |")
        lines += ["", "score = Σ weight × value / Σ weight"]
    geo = grasp.geometry
    facts = [f"width {grasp.width_m * 1000:.1f} mm"]
    if "width_margin_m" in geo:
        facts.append(f"{geo['width_margin_m'] * 1000:.1f} mm of opening left")
    if "contact_deg" in geo:
        facts.append(f"contacts {geo['contact_deg']:.1f}° off the closing line")
    if "approach_deg" in geo:
        facts.append(f"approach {geo['approach_deg']:.1f}° off straight down")
    if "pads_on_part" in geo:
        facts.append(f"{geo['pads_on_part'] * 100:.0f} % of the pads' contacts on the part")
    lines += ["", "; ".join(facts)]
    return "\n".join(lines)
