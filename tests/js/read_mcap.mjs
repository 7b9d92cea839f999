// An independent MCAP reader for planner-svc's tests: @mcap/core (the TypeScript implementation)
// reads a file and prints, as one JSON object, what it found: header, schemas (with the sha256
// of their data), channels, metadata, the summary's statistics, and the messages counted per
// topic.  Zstandard chunks are decompressed with fzstd (pure JavaScript).
//
//   node read_mcap.mjs FILE            the indexed reader (a finished file: summary and index)
//   node read_mcap.mjs FILE --stream   the streaming reader, in file order (also a file whose
//                                      writer was killed: reading stops at the cut, "error" says why)
//   node read_mcap.mjs FILE --times    the indexed reader, and "times": per message in log-time order,
//                                      its {sec, nsec} (format @2) as exact nanoseconds (BigInt, as a
//                                      string), the MCAP publish time (BigInt, string), and the
//                                      event's time_ns as JSON.parse reads it (a double)
import { createHash } from "node:crypto";
import { open, readFile } from "node:fs/promises";

import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { decompress } from "fzstd";

const decompressHandlers = {
  zstd: (data, size) => {
    const out = decompress(data);
    if (BigInt(out.byteLength) !== size) throw new Error("zstd: unexpected decompressed size");
    return out;
  },
};
const sha256 = (bytes) => createHash("sha256").update(bytes).digest("hex");
const text = new TextDecoder();

function schemaOf(s) {
  return { id: s.id, name: s.name, encoding: s.encoding, sha256: sha256(s.data) };
}
function channelOf(c) {
  return {
    id: c.id,
    topic: c.topic,
    schemaId: c.schemaId,
    messageEncoding: c.messageEncoding,
    metadata: Object.fromEntries(c.metadata),
  };
}

class Tally {
  constructor(channels) {
    this.channels = channels; // id -> topic
    this.counted = {};
    this.lastSeq = {};
    this.sequencesIncrease = true;
    this.jsonOk = true;
  }
  add(m) {
    const topic = this.channels.get(m.channelId) ?? `#${m.channelId}`;
    this.counted[topic] = (this.counted[topic] ?? 0) + 1;
    const last = this.lastSeq[topic];
    if (last !== undefined && m.sequence <= last) this.sequencesIncrease = false;
    this.lastSeq[topic] = m.sequence;
    let doc;
    try {
      doc = JSON.parse(text.decode(m.data));
    } catch {
      this.jsonOk = false;
      return;
    }
    if (this.times) {
      const t = doc.time;
      const exact =
        t && Number.isSafeInteger(t.sec) && Number.isSafeInteger(t.nsec)
          ? (BigInt(t.sec) * 1000000000n + BigInt(t.nsec)).toString()
          : null;
      this.times.push({
        topic,
        seq: doc.seq,
        time: exact,
        publishTime: m.publishTime.toString(),
        parsedTimeNs: doc.event?.time_ns ?? null,
      });
    }
  }
}

async function indexed(path) {
  const fh = await open(path, "r");
  try {
    const readable = {
      size: async () => BigInt((await fh.stat()).size),
      read: async (offset, length) => {
        const buf = new Uint8Array(Number(length));
        await fh.read(buf, 0, Number(length), Number(offset));
        return buf;
      },
    };
    const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
    const channels = new Map([...reader.channelsById].map(([id, c]) => [id, c.topic]));
    const tally = new Tally(channels);
    if (withTimes) tally.times = [];
    for await (const m of reader.readMessages()) tally.add(m);
    const metadata = [];
    for await (const m of reader.readMetadata()) {
      metadata.push({ name: m.name, metadata: Object.fromEntries(m.metadata) });
    }
    const st = reader.statistics;
    return {
      reader: "McapIndexedReader",
      profile: reader.header.profile,
      library: reader.header.library,
      schemas: [...reader.schemasById.values()].map(schemaOf),
      channels: [...reader.channelsById.values()].map(channelOf),
      metadata,
      statistics: st && {
        messageCount: Number(st.messageCount),
        chunkCount: st.chunkCount,
        channelMessageCounts: Object.fromEntries(
          [...st.channelMessageCounts].map(([id, n]) => [channels.get(id), Number(n)]),
        ),
      },
      counted: tally.counted,
      jsonOk: tally.jsonOk,
      ...(withTimes ? { times: tally.times } : {}),
    };
  } finally {
    await fh.close();
  }
}

async function stream(path) {
  const reader = new McapStreamReader({ decompressHandlers });
  reader.append(await readFile(path));
  const out = { reader: "McapStreamReader", schemas: [], channels: [], metadata: [], error: null };
  const channels = new Map();
  const tally = new Tally(channels);
  try {
    for (let r; (r = reader.nextRecord()); ) {
      if (r.type === "Header") Object.assign(out, { profile: r.profile, library: r.library });
      else if (r.type === "Schema") out.schemas.push(schemaOf(r));
      else if (r.type === "Channel") {
        channels.set(r.id, r.topic);
        out.channels.push(channelOf(r));
      } else if (r.type === "Metadata") {
        out.metadata.push({ name: r.name, metadata: Object.fromEntries(r.metadata) });
      } else if (r.type === "Message") tally.add(r);
    }
  } catch (err) {
    out.error = String(err.message ?? err);
  }
  out.done = reader.done();
  Object.assign(out, {
    counted: tally.counted,
    sequencesIncrease: tally.sequencesIncrease,
    jsonOk: tally.jsonOk,
  });
  return out;
}

const [path, mode] = process.argv.slice(2);
const withTimes = mode === "--times";
if (!path) {
  console.error("usage: node read_mcap.mjs FILE [--stream | --times]");
  process.exit(2);
}
const result = mode === "--stream" ? await stream(path) : await indexed(path);
process.stdout.write(JSON.stringify(result) + "\n");
