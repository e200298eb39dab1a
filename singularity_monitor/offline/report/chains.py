"""OUT/report.html of a run over several chains (``--params`` with ``chains:``): one row per
chain, each led by that chain's own verdict banner (the certified radius and the uncertainty
box first, the paper's estimate beside them: :func:`.guarantee.verdict`, recorded in each
chain's summary.json under ``verdict``), and a link to the chain's full page
``<chain>/report.html``. The chains are not merged: each arm's guarantee is its own."""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from singularity_monitor.offline.report.render import render, write_atomic
from singularity_monitor.offline.report.views import Table, cell, num, row, table

__all__ = ["LEVEL_WORDS", "chains_report"]

#: the banner's level as the index says it (the worst level of the chains heads the page)
LEVEL_WORDS = {"ok": "OK", "warn": "WARN", "bad": "ERROR"}
_ORDER = ("ok", "warn", "bad")
#: this index's file name, and each chain's page of a replay or validate
PAGE = "report.html"


def _chain_text(s: Mapping[str, Any]) -> str:
    base, tip = s.get("base_link"), s.get("tip_link")
    return f"{base} → {tip}" if base and tip else "—"


def _lambda_text(s: Mapping[str, Any]) -> str:
    lam = s.get("lambda_min")
    smallest = lam.get("min") if isinstance(lam, dict) else s.get("nominal_min_lambda_min")
    return f"{num(smallest, none='—')} (λ0 = {float(s['lambda_0']):g})" \
        if s.get("lambda_0") is not None else num(smallest, none="—")


def _chains_table(summaries: Mapping[str, Mapping[str, Any]], page: str) -> Table:
    body = []
    for chain, s in summaries.items():
        v = s.get("verdict") or {"cls": "bad", "lines": ["no report for this chain"]}
        body.append(row([
            cell(chain, head=True),
            _chain_text(s),
            cell(LEVEL_WORDS[v["cls"]], cls=v["cls"]),
            cell(list(v["lines"])),
            _lambda_text(s),
            cell(f"{chain}/{page}"),
        ], id=f"chain-{chain}", data_level=v["cls"]))
    return table(["chain", "base → tip", "level", "verdict (the guarantee first)",
                  "smallest λmin", "full page"], body, id="chains")


def chains_report(out_dir: Path, kind: str, bag: str,
                  summaries: Mapping[str, Mapping[str, Any]], page: str = PAGE) -> str:
    """Write ``out_dir/report.html``: the verdict of every chain of a replay, validate or fleet
    run (``summaries``: chain -> that chain's summary.json dict, or what fleet gives of it,
    with ``verdict``; its full page ``out_dir/<chain>/<page>``); returns the file name."""
    levels = [(s.get("verdict") or {}).get("cls", "bad") for s in summaries.values()]
    worst = max(levels, key=_ORDER.index) if levels else "bad"
    context = {
        "title": f"{kind}: {len(summaries)} chains — {Path(bag).name or bag}",
        "kind": kind, "source": ("bags " if kind == "fleet" else "bag ") + bag,
        "chains": list(summaries),
        "level": worst, "level_word": LEVEL_WORDS[worst],
        "chains_table": _chains_table(summaries, page), "page": page,
    }
    return write_atomic(Path(out_dir) / PAGE, render("chains_report.html", **context))
