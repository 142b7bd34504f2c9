// Independent MCAP reader for tests/test_mcap_interop.py: `node read.mjs FILE` prints a JSON
// summary of FILE read with @mcap/core (+ @mcap/nodejs, fzstd for zstd chunks):
//   {summary, messages, counts: {topic: n}, schemas: {topic: schema name | null},
//    schemaEncodings, messageEncodings, metadata: [names], sha256: {topic: digest of payloads}}
// The indexed reader is used when the file has a summary; otherwise the stream reader.
import { createHash } from "node:crypto";
import { open, readFile } from "node:fs/promises";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import { decompress } from "fzstd";

const decompressHandlers = {
  zstd: (buffer, decompressedSize) => decompress(buffer, new Uint8Array(Number(decompressedSize))),
};

function summarise(channels, schemas, messages, metadataNames, hasSummary) {
  const counts = {};
  const digests = {};
  for (const m of messages) {
    const topic = channels.get(m.channelId).topic;
    counts[topic] = (counts[topic] ?? 0) + 1;
    (digests[topic] ??= createHash("sha256")).update(m.data);
  }
  const schemaOf = {};
  const schemaEncodings = {};
  const messageEncodings = {};
  for (const ch of channels.values()) {
    const schema = schemas.get(ch.schemaId);
    schemaOf[ch.topic] = schema ? schema.name : null;
    if (schema) schemaEncodings[schema.name] = schema.encoding;
    messageEncodings[ch.topic] = ch.messageEncoding;
  }
  const sha256 = Object.fromEntries(Object.entries(digests).map(([t, h]) => [t, h.digest("hex")]));
  return {
    summary: hasSummary, messages: messages.length, counts, schemas: schemaOf,
    schemaEncodings, messageEncodings, metadata: metadataNames, sha256,
  };
}

async function readIndexed(path) {
  const handle = await open(path, "r");
  try {
    const reader = await McapIndexedReader.Initialize({ readable: new FileHandleReadable(handle), decompressHandlers });
    const messages = [];
    for await (const m of reader.readMessages({ validateCrcs: true })) messages.push(m);
    const metadata = [];
    for await (const md of reader.readMetadata()) metadata.push(md.name);
    return summarise(reader.channelsById, reader.schemasById, messages, metadata, true);
  } finally {
    await handle.close();
  }
}

async function readStreamed(path) {
  const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  reader.append(await readFile(path));
  const channels = new Map();
  const schemas = new Map();
  const messages = [];
  const metadata = [];
  let record;
  while ((record = reader.nextRecord())) {
    if (record.type === "Channel") channels.set(record.id, record);
    else if (record.type === "Schema") schemas.set(record.id, record);
    else if (record.type === "Message") messages.push(record);
    else if (record.type === "Metadata") metadata.push(record.name);
  }
  return summarise(channels, schemas, messages, metadata, false);
}

const path = process.argv[2];
if (!path) {
  console.error("usage: node read.mjs FILE.mcap");
  process.exit(2);
}
let out;
try {
  out = await readIndexed(path);
} catch (indexedError) {
  try {
    out = await readStreamed(path);
    out.indexedError = String(indexedError);
  } catch (err) {
    console.error(`${path}: ${err}`);
    process.exit(1);
  }
}
console.log(JSON.stringify(out));
