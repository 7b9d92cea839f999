"""The scene channel (``foxglove.SceneUpdate``) of compacted recordings.

Expected values come from outside the scene code: the map file (vertex and connection counts),
the engine's own outputs as the driver kept them (each agent's last answer, the fleet's
knowledge updates), the official Python MCAP reader, and ``jsonschema`` validation.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from mcap.reader import make_reader
from planner_replay.check import check

from planner_svc.messages import Action, PlanUpdate, SendKnowledge, SendReply, SendUpdate
from planner_svc.record import open_recordings
from planner_svc.record.format import OUTPUTS_TOPIC
from planner_svc.record.scene import COLORS, SCENE_SCHEMA, SCENE_TOPIC, scene_update_schema
from planner_svc.schemagen import foxglove_problems
from tests.paths import ROOT
from tests.unit.record.test_record_writer import FIG2, OFFICE, fleet_run, record


def scene_of(path: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The schema (parsed) and the messages (parsed, log-time order) of the scene channel."""
    with open(path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        assert summary is not None
        (ch,) = [c for c in summary.channels.values() if c.topic == SCENE_TOPIC]
        schema = summary.schemas[ch.schema_id]
        assert (schema.name, schema.encoding, ch.message_encoding) == (SCENE_SCHEMA, "jsonschema", "json")
        msgs = [json.loads(m.data) for _, _, m in r.iter_messages(topics=[SCENE_TOPIC], log_time_order=True)]
    return json.loads(schema.data), msgs


def last_entities(msgs: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for m in msgs:
        for e in m["entities"]:
            out[e["id"]] = e
    return out


def test_the_scene_validates_and_shows_maps_switches_and_agents(tmp_path: Path) -> None:
    d = fleet_run()
    rec = record(d, tmp_path)
    (path,) = rec.paths
    schema, msgs = scene_of(path)
    assert not foxglove_problems(schema)
    for m in msgs:
        jsonschema.validate(m, schema)
    ents = last_entities(msgs)
    # the map: one sphere per vertex, two points per certain connection, one line per switch
    office = ents["map/office"]
    assert len(office["spheres"]) == len(OFFICE.spec.vertices)
    assert sum(len(line["points"]) for line in office["lines"]) == 2 * len(OFFICE.spec.edges)
    assert len(ents["map/office/switches"]["lines"]) == len(OFFICE.spec.switches)
    assert len(ents["map/figure2"]["spheres"]) == len(FIG2.spec.vertices)
    # door colours: what the fleet's knowledge updates said last, per switch
    known: dict[str, bool] = {}
    for outs in d.outputs:
        for o in outs:
            if isinstance(o, SendKnowledge) and o.update.map == "office":
                known.update((s.switch, s.open) for s in o.update.changed)
                for sid in o.update.expired:
                    known.pop(sid, None)
    assert known  # the run learns doors
    colours = [line["color"] for line in ents["map/office/switches"]["lines"]]
    for s, c in zip(OFFICE.spec.switches, colours, strict=True):
        want = "unknown" if s.id not in known else ("open" if known[s.id] else "closed")
        assert (c["r"], c["g"], c["b"], c["a"]) == COLORS[want], s.id
    # each agent where its last answer put it, with that answer's route
    last: dict[str, Action] = {}
    for outs in d.outputs:
        for o in outs:
            if isinstance(o, SendReply) and isinstance(o.answer, Action):
                last[o.answer.agent] = o.answer
            elif isinstance(o, SendUpdate) and isinstance(o.update, PlanUpdate):
                last[o.update.agent] = o.update.action
    assert {k.removeprefix("agent/") for k in ents if k.startswith("agent/")} == set(last)
    xy = {v.id: (v.x, v.y) for v in OFFICE.spec.vertices}
    for agent, a in last.items():
        e = ents[f"agent/{agent}"]
        assert dict((kv["key"], kv["value"]) for kv in e["metadata"])["at"] == a.at
        if a.map == "office" and xy[a.at][0] is not None:
            p = e["spheres"][0]["pose"]["position"]
            assert (p["x"], p["y"]) == pytest.approx(xy[a.at])
        n_route = len(e["lines"][0]["points"]) if e["lines"] else 0
        assert n_route == (len(a.path) if a.kind == "move" and len(a.path) >= 2 else 0)


def test_the_scene_is_derived_deterministically_and_check_verifies_it(tmp_path: Path) -> None:
    d = fleet_run()
    a = record(d, tmp_path / "a", max_bytes=30_000)  # rotated: several segments
    b = record(d, tmp_path / "b", max_bytes=30_000)
    assert len(a.paths) >= 3
    for pa, pb in zip(a.paths, b.paths, strict=True):
        assert scene_of(pa)[1] == scene_of(pb)[1]
    # a later segment opened alone still shows the maps (its first message is the full state)
    first = scene_of(a.paths[-1])[1][0]
    assert {"map/office", "map/figure2"} <= {e["id"] for e in first["entities"]}
    (recording,) = open_recordings([tmp_path / "a"])
    report = check(recording)
    assert report.ok, report.lines()
    assert report.scene_messages == sum(len(scene_of(p)[1]) for p in a.paths)


def test_check_notices_a_scene_that_is_not_the_records(tmp_path: Path) -> None:
    d = fleet_run()
    rec = record(d, tmp_path)
    (recording,) = open_recordings(rec.paths)
    for seg in recording.segments:  # (the reader's copy: as if the file said otherwise)
        orig = seg.entries

        def tampered(*args: Any, _seg: Any = seg, _orig: Any = orig, **kw: Any) -> Any:
            yield from _orig(*args, **kw)
            t, data = _seg.scene[-1]
            _seg.scene[-1] = (t, data.replace(b'"lobby"', b'"lab"', 1))

        seg.entries = tampered  # type: ignore[method-assign]
    report = check(recording)
    assert not report.ok and report.scene_problems
    assert any("SCENE MISMATCH" in line for line in report.lines())


def test_the_schema_is_foxglove_scene_update_shape() -> None:
    s = scene_update_schema()
    assert s["type"] == "object" and set(s["properties"]) == {"deletions", "entities"}
    ent = s["properties"]["entities"]["items"]["properties"]
    assert {"timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata"} <= set(ent)
    assert {"arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"} <= set(ent)
    line = ent["lines"]["items"]
    assert line["required"] == [
        "type",
        "pose",
        "thickness",
        "scale_invariant",
        "points",
        "color",
        "colors",
        "indices",
    ]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"deletions": [], "entities": [{"id": 3}]}, s)


LAYOUT = ROOT / "examples" / "foxglove-layout.json"


def _resolve(doc: Any, fields: list[str]) -> Any:
    for f in fields:
        if not isinstance(doc, dict) or f not in doc:
            return None
        doc = doc[f]
    return doc


def test_the_layout_shows_the_scene_the_decisions_and_their_expected_costs(tmp_path: Path) -> None:
    layout = json.loads(LAYOUT.read_text())
    panels = layout["configById"]
    kinds = {k.split("!")[0]: v for k, v in panels.items()}
    assert set(kinds) == {"3D", "RawMessages", "Plot"}

    def leaves(node: Any) -> set[str]:
        return {node} if isinstance(node, str) else leaves(node["first"]) | leaves(node["second"])

    assert leaves(layout["layout"]) == set(panels)  # every panel is placed, nothing else
    assert kinds["3D"]["topics"] == {SCENE_TOPIC: {"visible": True}}
    assert kinds["RawMessages"]["topicPath"] == OUTPUTS_TOPIC
    # each plotted path, evaluated on a real recording's outputs, yields the decisions' expected costs
    d = fleet_run()
    (path,) = record(d, tmp_path).paths
    with open(path, "rb") as f:
        outputs = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=[OUTPUTS_TOPIC])]
    plotted: list[float] = []
    for p in kinds["Plot"]["paths"]:
        topic, _, rest = p["value"].partition(".")
        assert topic == OUTPUTS_TOPIC
        plotted += [v for o in outputs if isinstance(v := _resolve(o, rest.split(".")), float | int)]
    want = []
    for outs in d.outputs:
        for o in outs:
            a = None
            if isinstance(o, SendReply) and isinstance(o.answer, Action):
                a = o.answer
            elif isinstance(o, SendUpdate) and isinstance(o.update, PlanUpdate):
                a = o.update.action
            if a is not None and a.expected_cost is not None:
                want.append(a.expected_cost)
    assert want and sorted(plotted) == pytest.approx(sorted(want))


def test_compacting_a_directory_later_carries_the_scene_from_file_to_file(tmp_path: Path) -> None:
    from planner_replay import cli

    d = fleet_run()
    rec = record(d, tmp_path, max_bytes=30_000, compact=False, scene=False)  # files without a scene
    assert len(rec.paths) >= 3
    assert cli.main(["compact", str(tmp_path)]) == 0
    for p in rec.paths[2:]:  # each later file starts with the whole state, both maps included
        first = scene_of(p)[1][0]
        assert {"map/office", "map/figure2"} <= {e["id"] for e in first["entities"]}
    # ... the same scene as the recorder draws live, as it records
    live = record(d, tmp_path / "live", max_bytes=30_000)
    assert [scene_of(p)[1] for p in rec.paths] == [scene_of(p)[1] for p in live.paths]
    # one file recovered on its own starts from nothing, says so, and still checks
    (recording,) = open_recordings([tmp_path / "live"])
    assert check(recording).ok
    alone = tmp_path / "alone"
    alone.mkdir()
    src = record(d, tmp_path / "raw", max_bytes=30_000, compact=False, scene=False).paths
    assert len(src) == len(d.events)  # (one event per file: each live file outgrows 30 kB at once)
    for p in src:
        (alone / p.name).write_bytes(p.read_bytes())
    j = 1  # the file of the second event, which loads figure2 (alone, the office is not known)
    assert cli.main(["compact", str(alone / src[j].name)]) == 0
    with open(alone / src[j].name, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    (ch,) = [c for c in summary.channels.values() if c.topic == SCENE_TOPIC]
    assert ch.metadata["start"] == "empty"
    ids = [e["id"] for e in scene_of(alone / src[j].name)[1][0]["entities"]]
    assert ids == ["map/figure2", "map/figure2/switches"]
    (recording,) = open_recordings([alone])
    report = check(recording)
    assert report.ok and report.scene_messages > 0, report.lines()


def _live_scene(path: Path) -> list[dict[str, Any]]:
    """The scene messages of a live file (no summary yet), streamed in file order."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    out = []
    with open(path, "rb") as f:
        try:
            for _, ch, m in NonSeekingReader(f).iter_messages(log_time_order=False):
                if ch.topic == SCENE_TOPIC:
                    out.append(json.loads(m.data))
        except McapError:  # (a live file ends without its summary: the reader says so at the end)
            pass
    return out


def test_a_live_file_shows_the_scene_while_it_is_written(tmp_path: Path) -> None:
    """A running recorder's file, read by the official streaming reader before it is finished:
    the maps and every agent so far, where the engine's own answers put them."""
    from planner_svc.record import Recorder, RecordOptions

    d = fleet_run()
    half = len(d.events) // 2
    rec = Recorder(tmp_path, d.engine.config, options=RecordOptions())
    try:
        for ev, outs in zip(d.events[:half], d.outputs[:half], strict=True):
            rec(ev, outs)
        (path,) = rec.paths
        msgs = _live_scene(path)  # (flushed before every answer: readable now)
    finally:
        rec.close()
    assert msgs
    schema = scene_update_schema()
    for m in msgs:
        jsonschema.validate(m, schema)
    ents = last_entities(msgs)
    assert {"map/office", "map/office/switches", "map/figure2"} <= set(ents)
    last: dict[str, Action] = {}
    for outs in d.outputs[:half]:
        for o in outs:
            if isinstance(o, SendReply) and isinstance(o.answer, Action):
                last[o.answer.agent] = o.answer
            elif isinstance(o, SendUpdate) and isinstance(o.update, PlanUpdate):
                last[o.update.agent] = o.update.action
    assert last
    for agent, a in last.items():
        meta = {kv["key"]: kv["value"] for kv in ents[f"agent/{agent}"]["metadata"]}
        assert (meta["at"], meta["kind"]) == (a.at, a.kind)
    # the compacted file carries the same scene, and check derives it again
    assert scene_of(path)[1][: len(msgs)] == msgs
    (recording,) = open_recordings([tmp_path])
    report = check(recording)
    assert report.ok and report.scene_messages == len(scene_of(path)[1]), report.lines()


def test_a_cut_live_file_recovers_with_the_scene_of_its_complete_events(tmp_path: Path) -> None:
    """A killed writer's file, cut at many places, recovered: each is a finished file that
    ``check`` compares strictly (every complete event's scene message, none of a lost one), and
    its scene is a prefix of the one the compaction path derives for a recording of the same
    run made without a live scene."""
    from planner_replay import cli

    d = fleet_run()
    live = record(d, tmp_path / "live", compact=False)
    data = live.paths[0].read_bytes()
    plain = record(d, tmp_path / "plain", compact=False, scene=False)
    assert cli.main(["compact", str(plain.paths[0])]) == 0  # (its scene drawn from its records)
    want_all = scene_of(plain.paths[0])[1]
    cut_dir = tmp_path / "cut"
    cut_dir.mkdir()
    target = cut_dir / live.paths[0].name
    sizes = set()
    from tests.unit.record.test_record_corpus import records

    # (cut between the first message and the summary: the header and schemas come first)
    first = min(p for p, op, _ in records(data) if op == 0x05)
    data_end = max(p for p, op, _ in records(data) if op == 0x0F)
    for frac in (0.2, 0.35, 0.5, 0.65, 0.8, 0.9, 1.0):  # (the first 10 %: the first map)
        for p in cut_dir.iterdir():
            p.unlink()
        target.write_bytes(data[: first + int((data_end - first) * frac)])
        assert cli.main(["recover", str(target)]) == 0
        (recording,) = open_recordings([cut_dir])
        report = check(recording)
        assert report.ok and recording.incomplete is None, report.lines()
        got = scene_of(target)[1]
        assert got and got == want_all[: len(got)], frac
        assert report.scene_messages == len(got)
        sizes.add(len(got))
    assert len(sizes) >= 4  # (the cuts fall in different places of the scene)


def test_record_no_scene_writes_none_and_compact_adds_it(tmp_path: Path) -> None:
    from planner_replay import cli

    from planner_svc.cli.serve import record_options, serve_parser

    opts = record_options(serve_parser().parse_args(["--record", str(tmp_path), "--record-no-scene"]))
    assert opts.scene is False and record_options(serve_parser().parse_args([])).scene is True
    d = fleet_run()
    rec = record(d, tmp_path / "r", scene=False)
    with open(rec.paths[0], "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and all(c.topic != SCENE_TOPIC for c in summary.channels.values())
    assert cli.main(["compact", str(rec.paths[0])]) == 0
    assert scene_of(rec.paths[0])[1]  # (derived from the records)
