// A teapluck log through Foxglove's own reader stack: @mcap/core's indexed
// reader with @mcap/support's decompression handlers and protobuf descriptor
// loader, the packages Foxglove opens MCAP files with.
//
// Checks: every channel's messages decode with the channel's schema (JSON
// against its JSON Schema's declared types; protobuf with the schema's
// FileDescriptorSet); the image annotations line up with the frames (each
// annotation's timestamp is a frame's timestamp and every point lies inside
// that frame); log times are wall-clock times (after 2020).
//
//   (cd benchmarks/foxglove && npm install)      # once; node_modules is ignored by git
//   node benchmarks/foxglove_decode.mjs LOG.mcap [more.mcap ...]
//
// Prints one line per channel and per check; exit status 1 on any failure.
import { open } from "node:fs/promises";
import { createRequire } from "node:module";

const require = createRequire(new URL("./foxglove/package.json", import.meta.url));
const { McapIndexedReader } = require("@mcap/core");
const { loadDecompressHandlers, protobufFromBinaryDescriptor } = require("@mcap/support");

const NS_2020 = 1577836800n * 1000000000n;

function fileReadable(handle, size) {
  return {
    size: async () => BigInt(size),
    read: async (offset, length) => {
      const buf = new Uint8Array(Number(length));
      await handle.read(buf, 0, Number(length), Number(offset));
      return buf;
    },
  };
}

function jsonTypeOk(value, schema) {
  if (!schema || !schema.type) return true;
  const types = Array.isArray(schema.type) ? schema.type : [schema.type];
  return types.some((t) => {
    switch (t) {
      case "null": return value === null;
      case "integer": return Number.isInteger(value);
      case "number": return typeof value === "number";
      case "string": return typeof value === "string";
      case "boolean": return typeof value === "boolean";
      case "array": return Array.isArray(value) && value.every((v) => jsonTypeOk(v, schema.items));
      case "object":
        return value !== null && typeof value === "object" && !Array.isArray(value) &&
          Object.entries(schema.properties ?? {}).every(([k, s]) => !(k in value) || jsonTypeOk(value[k], s));
      default: return true;
    }
  });
}

function imageSize(format, data) {
  if (format === "png") {
    const v = new DataView(data.buffer, data.byteOffset, data.byteLength);
    return [v.getUint32(16), v.getUint32(20)];
  }
  for (let i = 2; i + 9 < data.length;) { // JPEG: walk the markers to the start of frame
    if (data[i] !== 0xff) return null;
    const marker = data[i + 1];
    const len = (data[i + 2] << 8) | data[i + 3];
    if (marker >= 0xc0 && marker <= 0xcf && ![0xc4, 0xc8, 0xcc].includes(marker)) {
      return [(data[i + 7] << 8) | data[i + 8], (data[i + 5] << 8) | data[i + 6]];
    }
    i += 2 + len;
  }
  return null;
}

const ns = (ts) => BigInt(ts.seconds.toString()) * 1000000000n + BigInt(ts.nanos ?? 0);

async function check(path) {
  const handle = await open(path, "r");
  const { size } = await handle.stat();
  const reader = await McapIndexedReader.Initialize({
    readable: fileReadable(handle, size), decompressHandlers: await loadDecompressHandlers(),
  });
  const decoders = new Map();
  for (const [id, ch] of reader.channelsById) {
    const schema = reader.schemasById.get(ch.schemaId);
    if (ch.messageEncoding === "json") {
      const js = JSON.parse(new TextDecoder().decode(schema.data));
      decoders.set(id, (data) => {
        const obj = JSON.parse(new TextDecoder().decode(data));
        if (!jsonTypeOk(obj, js)) throw new Error("does not match its JSON Schema");
        return obj;
      });
    } else if (ch.messageEncoding === "protobuf") {
      const type = protobufFromBinaryDescriptor(schema.data).lookupType(schema.name);
      decoders.set(id, (data) => type.toObject(type.decode(data), { longs: String }));
    } else {
      decoders.set(id, () => { throw new Error(`no decoder for ${ch.messageEncoding}`); });
    }
  }
  const counts = new Map(), errors = new Map();
  const frames = new Map(); // timestamp ns -> [w, h]
  const annotations = []; // [topic, ann]
  let minLog = null;
  for await (const msg of reader.readMessages()) {
    const ch = reader.channelsById.get(msg.channelId);
    if (minLog === null || msg.logTime < minLog) minLog = msg.logTime;
    let dec;
    try {
      dec = decoders.get(msg.channelId)(msg.data);
    } catch (e) {
      errors.set(ch.topic, (errors.get(ch.topic) ?? 0) + 1);
      if (!errors.has(`${ch.topic}:first`)) errors.set(`${ch.topic}:first`, String(e.message ?? e));
      continue;
    }
    counts.set(ch.topic, (counts.get(ch.topic) ?? 0) + 1);
    if (ch.topic === "/camera/image") {
      frames.set(ns(dec.timestamp), imageSize(dec.format, Buffer.from(dec.data, "base64")));
    } else if (reader.schemasById.get(ch.schemaId).name === "foxglove.ImageAnnotations") {
      annotations.push([ch.topic, dec]);
    }
  }
  await handle.close();
  let failed = false;
  const stats = reader.statistics?.channelMessageCounts ?? new Map();
  console.log(`${path}: ${reader.channelsById.size} channels`);
  for (const [id, ch] of reader.channelsById) {
    const want = Number(stats.get(id) ?? 0n), got = counts.get(ch.topic) ?? 0, bad = errors.get(ch.topic) ?? 0;
    const schema = reader.schemasById.get(ch.schemaId);
    const ok = bad === 0 && got === want;
    failed ||= !ok;
    console.log(`  ${ok ? "ok  " : "FAIL"} ${ch.topic.padEnd(22)} ${schema.encoding}/${schema.name}: ${got} of ${want} decoded`
      + (bad ? `, ${bad} failed (first: ${errors.get(`${ch.topic}:first`)})` : ""));
  }
  let lined = 0, outside = 0, unmatched = 0;
  for (const [, ann] of annotations) {
    for (const p of [...(ann.points ?? []), ...(ann.texts ?? []).map((t) => ({ timestamp: t.timestamp, points: [t.position] }))]) {
      const size = frames.get(ns(p.timestamp));
      if (!size) { unmatched++; continue; }
      const [w, h] = size;
      for (const q of p.points ?? []) {
        if (!(q.x >= 0 && q.y >= -16 && q.x <= w && q.y <= h + 16)) outside++; // texts sit just above/below boxes
      }
      lined++;
    }
  }
  const annOk = unmatched === 0 && outside === 0 && lined > 0;
  failed ||= !annOk;
  console.log(`  ${annOk ? "ok  " : "FAIL"} image annotations: ${lined} on a frame with the same timestamp, ${unmatched} `
    + `without one, ${outside} points outside their frame (${frames.size} frames)`);
  const timeOk = minLog !== null && minLog > NS_2020;
  failed ||= !timeOk;
  console.log(`  ${timeOk ? "ok  " : "FAIL"} log times start ${minLog === null ? "-" :
    new Date(Number(minLog / 1000000n)).toISOString()}`);
  return !failed;
}

const paths = process.argv.slice(2);
if (!paths.length) {
  console.error("usage: node benchmarks/foxglove_decode.mjs LOG.mcap [more.mcap ...]");
  process.exit(2);
}
let ok = true;
for (const p of paths) ok = (await check(p)) && ok;
process.exit(ok ? 0 : 1);
