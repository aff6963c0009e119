// Independent MCAP reader check with @mcap/core (Foxglove's TypeScript implementation).
// Usage: node read_mcap.js FILE, with NODE_PATH=DIR/node_modules after
//   npm install --prefix DIR @mcap/core @foxglove/wasm-lz4 @foxglove/wasm-zstd   (DIR outside the repo)
// Reads the file twice: streaming with CRC validation, and through the summary/indexes; prints
// one JSON object {stream: {topic: count}, indexed: {topic: count}, schemas, metadata, attachments}.
"use strict";
const fs = require("fs");
const { McapStreamReader, McapIndexedReader } = require("@mcap/core");

async function main() {
  const file = process.argv[2];
  const lz4 = require("@foxglove/wasm-lz4");
  await lz4.isLoaded;
  let zstd = null;
  try { zstd = require("@foxglove/wasm-zstd"); await zstd.isLoaded; } catch (e) { zstd = null; }
  const handlers = {
    lz4: (buf, size) => lz4(buf, Number(size)),
  };
  if (zstd) handlers.zstd = (buf, size) => zstd.decompress(buf, Number(size));
  const bytes = new Uint8Array(fs.readFileSync(file));
  const reader = new McapStreamReader({ validateCrcs: true, decompressHandlers: handlers, includeChunks: false });
  reader.append(bytes);
  const channels = new Map();
  const stream = {};
  let schemas = 0, metadata = 0, attachments = 0, footer = false, rec;
  while ((rec = reader.nextRecord()) !== undefined) {
    if (rec.type === "Channel") channels.set(rec.id, rec.topic);
    else if (rec.type === "Schema") schemas++;
    else if (rec.type === "Metadata") metadata++;
    else if (rec.type === "Attachment") attachments++;
    else if (rec.type === "Footer") footer = true;
    else if (rec.type === "Message") {
      const t = channels.get(rec.channelId);
      if (t === undefined) throw new Error(`message on unknown channel ${rec.channelId}`);
      stream[t] = (stream[t] || 0) + 1;
    }
  }
  if (!reader.done()) throw new Error("stream reader did not reach the end magic");
  const readable = {
    size: async () => BigInt(bytes.length),
    read: async (offset, length) => bytes.subarray(Number(offset), Number(offset + length)),
  };
  const idx = await McapIndexedReader.Initialize({ readable, decompressHandlers: handlers });
  const indexed = {};
  for await (const m of idx.readMessages()) {
    const t = idx.channelsById.get(m.channelId).topic;
    indexed[t] = (indexed[t] || 0) + 1;
  }
  console.log(JSON.stringify({ stream, indexed, schemas, metadata, attachments, footer,
    statistics_messages: idx.statistics ? Number(idx.statistics.messageCount) : null }));
}
main().catch((e) => { console.error(String(e && e.stack || e)); process.exit(1); });
