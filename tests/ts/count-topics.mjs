// A second, independent MCAP reader for the tests (TypeScript @mcap/core, as Foxglove uses
// it). Prints {"reader": ..., "complete": bool, "counts": {topic: messages}} as JSON.
//
// A complete file is read through its index (McapIndexedReader); a file without a usable
// summary (a truncated .partial) record by record with McapStreamReader, up to the first
// record that is incomplete or unreadable.
//
// usage: node count-topics.mjs FILE.mcap
import { readFile } from "node:fs/promises";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";

const path = process.argv[2];
if (!path) {
  console.error("usage: node count-topics.mjs FILE.mcap");
  process.exit(2);
}
const bytes = new Uint8Array(await readFile(path));
const decompressHandlers = await loadDecompressHandlers();
const counts = {};
let reader = "indexed";
let complete = true;
let error = null;
const bump = (topic) => {
  counts[topic] = (counts[topic] ?? 0) + 1;
};

try {
  const indexed = await McapIndexedReader.Initialize({
    readable: {
      size: async () => BigInt(bytes.length),
      read: async (offset, length) => bytes.subarray(Number(offset), Number(offset + length)),
    },
    decompressHandlers,
  });
  for (const channel of indexed.channelsById.values()) counts[channel.topic] ??= 0;
  for await (const msg of indexed.readMessages()) {
    JSON.parse(new TextDecoder().decode(msg.data));
    bump(indexed.channelsById.get(msg.channelId).topic);
  }
} catch (e) {
  reader = "stream";
  complete = false;
  for (const k of Object.keys(counts)) delete counts[k];
  const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  stream.append(bytes);
  const topics = new Map();
  try {
    for (;;) {
      const rec = stream.nextRecord();
      if (rec === undefined) break;
      if (rec.type === "Channel") {
        topics.set(rec.id, rec.topic);
        counts[rec.topic] ??= 0;
      } else if (rec.type === "Message") {
        JSON.parse(new TextDecoder().decode(rec.data));
        bump(topics.get(rec.channelId));
      } else if (rec.type === "Footer") {
        complete = true;
      }
    }
  } catch (e2) {
    error = String(e2);
  }
  if (error === null && !stream.done()) error = "the file ends inside a record";
}
console.log(JSON.stringify({ reader, complete, error, counts }));
