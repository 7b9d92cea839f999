"""Loading map files (JSON, YAML, CTP, Nav2 GeoJSON, Open-RMF) into a :class:`UGraph`.

This module chooses the importer for a document or file and applies the import options; the
decoding, the validation with JSON paths and the helpers shared by the importers are in
:mod:`.mapcheck` (re-exported here, so ``from planner_svc.model.mapfile import validate`` keeps
working).  The import order is ``mapcheck`` < ``nav2``, ``rmf``, ``ctp`` < ``mapfile``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from planner_svc.errors import InvalidRequest, MapError, Problem
from planner_svc.model.ctp import parse_ctp
from planner_svc.model.importopts import ImportOptions, parse_sidecar, sidecar_path
from planner_svc.model.leandecode import LazyItems
from planner_svc.model.limits import DEFAULT_LIMITS, MapLimits
from planner_svc.model.mapcheck import (
    Arc,
    connections_document,
    decode_document,
    key_path,
    kind,
    pair_arcs,
    remap_problems,
    validate,
)
from planner_svc.model.nav2 import parse_geojson
from planner_svc.model.rmf import parse_nav_graph
from planner_svc.model.spec import MapSpec
from planner_svc.model.ugraph import UGraph

FORMATS = ("json", "yaml", "ctp", "geojson", "rmf")
_SUFFIX_FORMAT = {".json": "json", ".yaml": "yaml", ".yml": "yaml", ".graph": "ctp", ".geojson": "geojson"}


def detect_neighbour(doc: Any) -> str | None:
    """If ``doc`` is a file of a format next to the ones imported here, what to do instead."""
    if not isinstance(doc, dict):
        return None
    if doc.get("type") == "FeatureCollection":
        feats = doc.get("features")
        rmf_site = "site_name" in doc or "preferred_crs" in doc
        if isinstance(feats, list | LazyItems):
            rmf_site = rmf_site or any(
                isinstance(f, dict) and str(f.get("feature_type", "")).startswith("rmf_") for f in feats
            )
        if rmf_site:
            return (
                "this is an Open-RMF site GeoJSON (rmf_vertex / rmf_lane features), not a Nav2 route graph"
                " or a nav graph: generate the nav graphs with rmf_building_map_tools"
                " (`ros2 run rmf_building_map_tools building_map_generator nav SITE OUTDIR`) and load"
                " OUTDIR/0.yaml"
            )
        return None
    levels = doc.get("levels")
    building_keys = ("coordinate_system", "crowd_sim", "graphs", "reference_level_name")
    level_keys = ("elevation", "drawing", "measurements", "walls", "floors", "layers")
    is_building = any(k in doc for k in building_keys) or (
        isinstance(levels, dict)
        and any(isinstance(lv, dict) and any(k in lv for k in level_keys) for lv in levels.values())
    )
    if is_building and "vertices" not in doc:
        return (
            "this is an Open-RMF building map (.building.yaml from traffic-editor), not a nav graph:"
            " generate the nav graphs with `ros2 run rmf_building_map_tools building_map_generator nav"
            " FILE.building.yaml OUTDIR` and load OUTDIR/0.yaml (one file per fleet graph)"
        )
    return None


def spec_from_document(
    doc: Any,
    source: str = "map",
    options: ImportOptions | None = None,
    warnings: list[Problem] | None = None,
    limits: MapLimits = DEFAULT_LIMITS,
) -> MapSpec:
    """Validate a decoded document, recognising Nav2 route graphs and Open-RMF nav graphs.

    A GeoJSON ``FeatureCollection`` is read as a Nav2 route graph (:mod:`.nav2`); an object with a
    ``levels`` key and no ``vertices`` key as an Open-RMF nav graph (:mod:`.rmf`); anything else
    as a planner-svc map.  An Open-RMF building map or site GeoJSON is refused with one problem
    that says what the file is and which tool turns it into a nav graph.
    """
    hint = detect_neighbour(doc)
    if hint is not None:
        raise MapError([Problem("$", hint)], source)
    opts = options or ImportOptions()
    if isinstance(doc, dict) and doc.get("type") == "FeatureCollection":
        return parse_geojson(doc, source, options=opts, warnings=warnings, limits=limits)
    if isinstance(doc, dict) and "levels" in doc and "vertices" not in doc:
        return parse_nav_graph(doc, source, options=opts, warnings=warnings, limits=limits)
    return validate(doc, source, limits)


def load_spec(
    data: bytes | str,
    fmt: str = "json",
    source: str = "map",
    options: ImportOptions | None = None,
    warnings: list[Problem] | None = None,
    limits: MapLimits = DEFAULT_LIMITS,
) -> MapSpec:
    """Decode and validate map data in format ``fmt`` (one of :data:`FORMATS`).

    ``json`` and ``yaml`` documents are recognised by content (see :func:`spec_from_document`);
    ``geojson`` and ``rmf`` force the importer.  ``options`` are the importers' parameters;
    ``warnings``, if given, receives what an importer accepted but noted (a duplicate Nav2 edge
    id, a self-loop dropped).  Raises :class:`MapError`,
    :class:`~planner_svc.errors.LimitExceeded` (over ``limits``, checked before anything is
    built) or :class:`~planner_svc.errors.InvalidRequest` (unknown ``fmt``).
    """
    if isinstance(data, str):
        data = data.encode()
    limits.check("max_map_bytes", len(data), source)
    fmt = {"yml": "yaml", "nav2": "geojson", "graph": "ctp"}.get(fmt, fmt)
    if fmt == "ctp":
        return parse_ctp(data.decode("utf-8", errors="replace"), source=source, limits=limits)
    if fmt in ("geojson", "rmf"):
        if fmt == "geojson":  # features read one at a time, never the whole document (nav2.py)
            doc = decode_document(data, ".json", source, limits, lazy="features")
        else:
            doc = decode_document(data, ".yaml", source, limits)
        del data
        hint = detect_neighbour(doc)
        if hint is not None:
            raise MapError([Problem("$", hint)], source)
        opts = options or ImportOptions()
        if fmt == "geojson":
            return parse_geojson(doc, source, options=opts, warnings=warnings, limits=limits)
        return parse_nav_graph(doc, source, options=opts, warnings=warnings, limits=limits)
    if fmt not in ("json", "yaml"):
        raise InvalidRequest(f"unknown map format {fmt!r}; expected one of {', '.join(FORMATS)}")
    doc = decode_document(data, "." + fmt, source, limits)
    del data  # (the caller may hold it; this frame does not)
    return spec_from_document(doc, source, options, warnings, limits)


def import_options_for(path: str | Path, base: ImportOptions | None = None) -> ImportOptions:
    """``base`` (default: the defaults) with the map's sidecar file applied, if it has one.

    Raises :class:`MapError` for a bad sidecar, ``OSError`` if it exists but cannot be read.
    """
    opts = base or ImportOptions()
    side = sidecar_path(path)
    if not side.is_file():
        return opts
    return parse_sidecar(decode_document(side.read_bytes(), ".yaml", str(side)), str(side), opts)


def load_map(
    path: str | Path,
    options: ImportOptions | None = None,
    warnings: list[Problem] | None = None,
    overrides: dict[str, Any] | None = None,
    fmt: str | None = None,
    limits: MapLimits = DEFAULT_LIMITS,
) -> UGraph:
    """Load a map file; the format follows the suffix (or ``fmt``).

    ``.json`` and ``.yaml``/``.yml`` (a planner-svc map, or a Nav2 or Open-RMF graph recognised
    by content), ``.geojson`` (a Nav2 route graph) and ``.graph`` (the CTP format); any other
    suffix is read as JSON.  The importers' parameters are ``options`` (default: the defaults),
    then the map's sidecar file (:func:`~.importopts.sidecar_path`), then ``overrides`` (the
    command line's explicit values).  Raises :class:`MapError` (every problem, with its path),
    :class:`~planner_svc.errors.LimitExceeded` (a file over ``limits.max_map_bytes`` is refused
    before it is read; see :func:`load_spec` for the other bounds) or ``OSError`` if the file
    cannot be read.
    """
    p = Path(path)
    limits.check("max_map_bytes", p.stat().st_size, str(p))
    opts = import_options_for(p, options)
    if overrides:
        opts = opts.updated(overrides, "command line")
    kind_ = fmt or _SUFFIX_FORMAT.get(p.suffix.lower(), "json")
    return UGraph(load_spec(p.read_bytes(), kind_, str(p), opts, warnings, limits))


def loads_map(
    data: bytes | str,
    fmt: str = "json",
    source: str = "map",
    options: ImportOptions | None = None,
    warnings: list[Problem] | None = None,
    limits: MapLimits = DEFAULT_LIMITS,
) -> UGraph:
    """Like :func:`load_map` for in-memory data in format ``fmt`` (see :func:`load_spec`)."""
    return UGraph(load_spec(data, fmt, source, options, warnings, limits))


__all__ = [
    "FORMATS",
    "Arc",
    "MapSpec",
    "connections_document",
    "decode_document",
    "detect_neighbour",
    "import_options_for",
    "key_path",
    "kind",
    "load_map",
    "load_spec",
    "loads_map",
    "pair_arcs",
    "remap_problems",
    "spec_from_document",
    "validate",
]
