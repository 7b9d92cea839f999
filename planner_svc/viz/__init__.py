"""Pictures: maps and conditional plans (:mod:`.mapdraw`), evaluation plots (:mod:`.evalplot`).

An adapter: it reads files and writes images; the planning core never imports it.  matplotlib
is the optional extra ``plot`` (``pip install "planner-svc[plot]"``): importing this package
does not import it, and every entry point calls :func:`require_matplotlib` (a typed
``missing_extra`` error) and :func:`check_output` before any work.

Images are reproducible: SVG files carry no date and a fixed id salt, so the same input gives
the same bytes (layouts never depend on ``PYTHONHASHSEED``, see :mod:`.layout`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from planner_svc.errors import InvalidRequest, MissingExtra
from planner_svc.outputs import output_file

IMAGE_SUFFIXES = (".png", ".svg")


def require_matplotlib(what: str = "drawing") -> None:
    """Select matplotlib's non-interactive Agg backend, or raise :class:`MissingExtra`."""
    try:
        import matplotlib
    except ImportError:
        raise MissingExtra(
            f"{what} needs matplotlib, the optional extra 'plot': pip install \"planner-svc[plot]\""
        ) from None
    matplotlib.use("Agg")
    matplotlib.rcParams["svg.hashsalt"] = "planner-svc"
    matplotlib.rcParams["svg.fonttype"] = "none"  # text stays text (smaller, searchable)


def check_output(path: str | Path, suffixes: tuple[str, ...] = IMAGE_SUFFIXES, option: str = "-o") -> Path:
    """``path`` if an image can be written there: a known suffix, an existing writable folder,
    not a folder itself.  Raises :class:`InvalidRequest` otherwise (checked before any work)."""
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise InvalidRequest(
            f"{option} {str(path)!r}: the file name must end in {' or '.join(suffixes)} (the image format)"
        )
    return output_file(p, option)


def save(fig: Any, path: Path, dpi: int = 110) -> Path:
    """Write ``fig`` to ``path`` (PNG or SVG by suffix) without a date, so SVG bytes are stable."""
    fmt = path.suffix.lower().lstrip(".")
    if fmt == "svg":
        fig.savefig(path, format=fmt, dpi=dpi, metadata={"Date": None})
    else:
        fig.savefig(path, format=fmt, dpi=dpi, pil_kwargs={"optimize": True})
    return path
