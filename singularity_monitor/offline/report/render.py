"""Pages from the package's jinja2 templates, with autoescape, written whole or not at all.

The templates (``offline/templates/*.html``, package data) hold the markup and the CSS; the
Python modules only gather numbers and text. Autoescape is on for every template and no value
is marked safe, so every string from a bag (robot, link and joint names from a URDF nobody
vetted, topic names, notes) reaches the page escaped. PNGs are embedded as base64 ``data:``
URIs: no script, nothing fetched, the page opens from a mail attachment as it is.
"""
from __future__ import annotations

import base64
from functools import lru_cache
from pathlib import Path
from typing import Any

from singularity_monitor.errors import ReplayError

__all__ = ["TEMPLATES", "figure", "render", "write_atomic"]

TEMPLATES = Path(__file__).resolve().parent.parent / "templates"


@lru_cache(maxsize=1)
def _environment():
    import jinja2

    return jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)),
                              autoescape=True, undefined=jinja2.StrictUndefined,
                              trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True)


def render(template: str, **context: Any) -> str:
    import singularity_monitor

    return _environment().get_template(template).render(
        version=singularity_monitor.__version__, **context)


def write_atomic(path: Path, text: str) -> str:
    """``path`` whole or not at all (``<name>.part``, then renamed); its file name."""
    tmp = path.with_name(path.name + ".part")
    try:
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ReplayError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path.name


def png_size(data: bytes) -> tuple[int | None, int | None]:
    if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR":
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    return None, None


def figure(data: bytes, name: str, caption: str) -> dict[str, Any]:
    """What the figure macro needs for one embedded PNG."""
    w, h = png_size(data)
    return {"src": "data:image/png;base64," + base64.b64encode(data).decode("ascii"),
            "name": name, "width": w, "height": h, "caption": caption,
            "id": f"plot-{name.rsplit('.', 1)[0]}"}
