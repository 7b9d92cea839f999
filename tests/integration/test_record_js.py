"""A second, independent MCAP implementation reads our recordings: ``@mcap/core`` (TypeScript)
in Node.js agrees with us on schemas, channels, metadata and message counts, for finished
files (its indexed reader) and for a file whose writer was killed (its streaming reader).

The reader is ``tests/js/read_mcap.mjs``; its dependencies (``tests/js/package.json``, pinned
by ``package-lock.json``) are used from ``tests/js/node_modules`` if present (CI:
``npm ci --prefix tests/js``), else installed once with ``npm ci`` into a cache directory
(``$PLANNER_SVC_JS_CACHE``, default ``~/.cache/planner-svc/js-<hash of the lock file>``).
Skipped, saying why, without ``node`` and ``npm`` or when the install fails (no registry).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import msgspec
import pytest

from planner_svc.record import Recorder, RecordOptions
from planner_svc.record.format import EVENTS_TOPIC, OUTPUTS_TOPIC
from planner_svc.record.mcapread import Channel, McapRecords, Message, Metadata, Schema
from planner_svc.record.scene import SCENE_TOPIC
from tests.unit.record.test_record_writer import fleet_run, record

ROOT = Path(__file__).resolve().parents[2]
JS = ROOT / "tests" / "js"
SCRIPT = "read_mcap.mjs"
SCHEMAS = "foxglove_schema.mjs"


def _installed(d: Path) -> bool:
    return (
        (d / "node_modules" / "@mcap" / "core" / "package.json").is_file()
        and (d / "node_modules" / "fzstd").is_dir()
        and (d / "node_modules" / "@foxglove" / "schemas" / "package.json").is_file()
    )


@pytest.fixture(scope="module")
def js_dir() -> Path:
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("node and npm are needed to run the @mcap/core reader (not found on PATH)")
    if _installed(JS):
        return JS
    key = hashlib.sha256(
        (JS / "package-lock.json").read_bytes() + (JS / "package.json").read_bytes()
    ).hexdigest()
    base = Path(os.environ.get("PLANNER_SVC_JS_CACHE") or Path.home() / ".cache" / "planner-svc")
    d = base / f"js-{key[:16]}"
    if not _installed(d):
        base.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=base, prefix="js-install-"))
        for name in ("package.json", "package-lock.json"):
            shutil.copyfile(JS / name, tmp / name)
        p = subprocess.run(
            ["npm", "ci", "--no-audit", "--no-fund", "--ignore-scripts"],
            cwd=tmp,
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )
        if p.returncode != 0:
            shutil.rmtree(tmp, ignore_errors=True)
            pytest.skip(f"npm ci of @mcap/core failed (no registry?): {p.stderr.strip()[-300:]}")
        try:
            os.replace(tmp, d)
        except OSError:  # another run installed it meanwhile
            shutil.rmtree(tmp, ignore_errors=True)
    for script in (SCRIPT, SCHEMAS):
        shutil.copyfile(JS / script, d / script)
    return d


def node_read(js_dir: Path, path: Path, stream: bool = False, times: bool = False) -> dict[str, Any]:
    mode = ["--stream"] if stream else ["--times"] if times else []
    args = ["node", str(js_dir / SCRIPT), str(path), *mode]
    p = subprocess.run(args, capture_output=True, text=True, timeout=120, check=False)
    assert p.returncode == 0, p.stderr
    out: dict[str, Any] = json.loads(p.stdout)
    return out


def ours(path: Path) -> dict[str, Any]:
    """What our reader finds: schemas, channels, metadata, messages per topic."""
    schemas, channels, metadata = [], [], []
    topics: dict[int, str] = {}
    counted: dict[str, int] = {}
    stream = McapRecords(path)
    for r in stream:
        if isinstance(r, Schema):
            schemas.append(
                {
                    "id": r.id,
                    "name": r.name,
                    "encoding": r.encoding,
                    "sha256": hashlib.sha256(r.data).hexdigest(),
                }
            )
        elif isinstance(r, Channel):
            topics[r.id] = r.topic
            channels.append(
                {
                    "id": r.id,
                    "topic": r.topic,
                    "schemaId": r.schema_id,
                    "messageEncoding": r.message_encoding,
                    "metadata": r.metadata,
                }
            )
        elif isinstance(r, Metadata):
            metadata.append({"name": r.name, "metadata": r.metadata})
        elif isinstance(r, Message):
            counted[topics[r.channel_id]] = counted.get(topics[r.channel_id], 0) + 1
    return {
        "schemas": schemas,
        "channels": channels,
        "metadata": metadata,
        "counted": counted,
        "finished": stream.finished,
    }


def test_mcap_core_reads_our_finished_files(js_dir: Path, tmp_path: Path) -> None:
    d = fleet_run()
    rec = record(d, tmp_path, max_bytes=10_000)
    assert len(rec.paths) >= 2
    total: dict[str, int] = {}
    for path in rec.paths:
        js = node_read(js_dir, path)
        py = ours(path)
        assert py["finished"] and js["library"].startswith("planner-svc/")
        assert js["schemas"] == py["schemas"] and len(js["schemas"]) == 3  # events, outputs, scene
        assert js["channels"] == py["channels"] and len(js["channels"]) == 3
        assert js["metadata"] == py["metadata"] and js["metadata"][0]["name"] == "run"
        stats = {k: v for k, v in js["statistics"]["channelMessageCounts"].items() if v}
        assert js["counted"] == py["counted"] == stats
        assert js["jsonOk"]
        for k, v in js["counted"].items():
            total[k] = total.get(k, 0) + v
    scene = total.pop(SCENE_TOPIC)
    assert total == {"/planner/events": len(d.events), "/planner/outputs": sum(map(len, d.outputs))}
    assert scene > len(rec.paths)  # (the state at each file's start, and the changes)


def test_mcap_core_streams_a_file_whose_writer_was_killed(js_dir: Path, tmp_path: Path) -> None:
    d = fleet_run()
    rec = Recorder(tmp_path, d.engine.config, options=RecordOptions())
    n = len(d.events) - 4
    for ev, outs in list(zip(d.events, d.outputs, strict=True))[:n]:
        rec(ev, outs)
    killed = tmp_path / "killed.mcap"
    shutil.copyfile(rec.paths[0], killed)  # as if killed now: no summary, no footer
    rec.close()
    js = node_read(js_dir, killed, stream=True)
    py = ours(killed)
    assert not py["finished"] and not js["done"]
    assert js["counted"] == py["counted"]
    counted = dict(js["counted"])
    assert counted.pop(SCENE_TOPIC) > 0  # (the live scene: drawn as the file is written)
    assert counted == {"/planner/events": n, "/planner/outputs": sum(map(len, d.outputs[:n]))}
    assert js["schemas"] == py["schemas"] and js["channels"] == py["channels"]
    assert js["sequencesIncrease"] and js["jsonOk"]


def test_mcap_core_reads_a_finished_file_that_was_not_compacted(js_dir: Path, tmp_path: Path) -> None:
    """Our live writer's own summary: the indexed reader accepts it (footer, summary CRC,
    statistics, metadata index) though it has no chunks to seek; the streaming reader reads
    every message."""
    d = fleet_run()
    (path,) = record(d, tmp_path, compact=False).paths
    from mcap.reader import make_reader

    with open(path, "rb") as f:  # (the scene's count: the official Python reader's)
        scene = sum(1 for _ in make_reader(f).iter_messages(topics=[SCENE_TOPIC]))
    assert scene > 0
    n = {"/planner/events": len(d.events), "/planner/outputs": sum(map(len, d.outputs)), SCENE_TOPIC: scene}
    js = node_read(js_dir, path)
    py = ours(path)
    assert js["statistics"]["chunkCount"] == 0 and js["statistics"]["channelMessageCounts"] == n
    assert js["statistics"]["messageCount"] == sum(n.values())
    assert (
        js["schemas"] == py["schemas"]
        and js["channels"] == py["channels"]
        and js["metadata"] == py["metadata"]
    )
    streamed = node_read(js_dir, path, stream=True)
    assert streamed["done"] and streamed["error"] is None and streamed["counted"] == n == py["counted"]


def test_mcap_core_reads_every_format_2_time_exactly(js_dir: Path, tmp_path: Path) -> None:
    """Format @2: JavaScript gets each record's time exactly from ``{sec, nsec}`` (two safe
    integers), where ``JSON.parse`` of the nanosecond integer rounds it.  The expected times are
    the events' own ``time_ns`` (today's epoch range, odd nanoseconds), not what our reader says."""
    d = fleet_run()
    base = 1_765_432_109_876_543_211  # > 2^53: a double cannot hold it
    events = [msgspec.structs.replace(ev, time_ns=base + 1_000_003 * i) for i, ev in enumerate(d.events)]
    rec = Recorder(tmp_path, d.engine.config, options=RecordOptions())
    for ev, outs in zip(events, d.outputs, strict=True):
        rec(ev, outs)
    rec.close()
    (path,) = rec.paths
    js = node_read(js_dir, path, times=True)
    want_events = [str(ev.time_ns) for ev in events]
    want_outputs = [str(ev.time_ns) for ev, outs in zip(events, d.outputs, strict=True) for _ in outs]
    got = {topic: [t for t in js["times"] if t["topic"] == topic] for topic in (EVENTS_TOPIC, OUTPUTS_TOPIC)}
    assert [t["time"] for t in got[EVENTS_TOPIC]] == want_events
    assert [t["time"] for t in got[OUTPUTS_TOPIC]] == want_outputs
    ours_ = [t for t in js["times"] if t["topic"] != SCENE_TOPIC]  # (scene stamps are in its entities)
    assert all(t["time"] == t["publishTime"] for t in ours_)  # MCAP's own uint64 agrees
    # ... and the plain integer is what JavaScript cannot read: JSON.parse rounds it
    parsed = [t["parsedTimeNs"] for t in got[EVENTS_TOPIC]]
    assert sum(int(p) != ev.time_ns for p, ev in zip(parsed, events, strict=True)) > len(events) // 2


def foxglove_schema(js_dir: Path, name: str) -> dict[str, Any]:
    """Foxglove's own published JSON Schema ``name`` (``@foxglove/schemas``, pinned by the lock)."""
    p = subprocess.run(
        ["node", str(js_dir / SCHEMAS), name], capture_output=True, text=True, timeout=60, check=False
    )
    assert p.returncode == 0, p.stderr
    out: dict[str, Any] = json.loads(p.stdout)[name]
    return out


def _shape(schema: Any) -> Any:
    """The fields of a schema, recursively: property names, which are required, item shapes."""
    if not isinstance(schema, dict):
        return None
    if "properties" in schema:
        return {
            "required": sorted(schema.get("required", [])),
            "properties": {k: _shape(v) for k, v in sorted(schema["properties"].items())},
        }
    if "items" in schema:
        return {"items": _shape(schema["items"])}
    if "oneOf" in schema:  # an enum (ours also says "type": "integer", as every field of ours has a type)
        return "enum"
    return schema.get("type")


def test_scene_messages_validate_against_foxglove_published_schema(js_dir: Path, tmp_path: Path) -> None:
    """Every scene message of a recording is a valid ``foxglove.SceneUpdate`` by Foxglove's own
    schema (not ours), and the schema we write in the file has the same fields, required the same."""
    import jsonschema
    from mcap.reader import make_reader

    from planner_svc.record.scene import SCENE_SCHEMA

    official = foxglove_schema(js_dir, "SceneUpdate")
    assert official["title"] == SCENE_SCHEMA
    validator = jsonschema.Draft202012Validator(official)
    d = fleet_run()
    rec = record(d, tmp_path, max_bytes=30_000)
    n = 0
    for path in rec.paths:
        with open(path, "rb") as f:
            r = make_reader(f)
            summary = r.get_summary()
            assert summary is not None
            (ch,) = [c for c in summary.channels.values() if c.topic == SCENE_TOPIC]
            ours_schema = json.loads(summary.schemas[ch.schema_id].data)
            for _, _, m in r.iter_messages(topics=[SCENE_TOPIC]):
                errors = [e.message for e in validator.iter_errors(json.loads(m.data))]
                assert not errors, errors[:3]
                n += 1
        assert _shape(ours_schema) == _shape(official)
    assert n > len(rec.paths)
