// Watches a sepf live view (`sepf up --view`) with Foxglove's own
// WebSocket protocol client, `@foxglove/ws-protocol` (npm), over `ws`:
// what the Foxglove app does when it connects, without the app.
//
//   npm install @foxglove/ws-protocol@0.8.0 ws@8.18.3
//   node watch.mjs ws://127.0.0.1:8765 [--seconds 5] [--stall-client]
//
// Subscribes to every advertised channel for --seconds and prints one JSON
// object: per topic its schema, encoding and message count, the first
// /sepf/reference message (JSON), and the first cloud's point count
// (decoded from the foxglove.PointCloud protobuf by hand: field 6 is the
// data, 12 bytes per point).
//
// --stall-client also opens a second connection that subscribes to
// everything and then never reads its socket: a viewer frozen on a slow
// link. The server must drop that client's messages, not slow down (the
// first client's counts show it), and the flight must lose nothing.

// The package is CommonJS: its named exports come through the default one.
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const url = process.argv[2] ?? "ws://127.0.0.1:8765";
const arg = (name, fallback) => {
  const i = process.argv.indexOf(name);
  return i >= 0 ? process.argv[i + 1] : fallback;
};
const seconds = Number(arg("--seconds", "5"));
const stall = process.argv.includes("--stall-client");
// The SDK's server speaks the protocol under the SDK's subprotocol names.
const SUBPROTOCOLS = ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL];

function connect(onChannels) {
  const ws = new WebSocket(url, SUBPROTOCOLS);
  const client = new FoxgloveClient({ ws });
  client.on("advertise", (channels) => onChannels(client, channels, ws));
  client.on("error", (e) => {
    console.error(`watch: ${e.message ?? e}`);
  });
  return { client, ws };
}

// Length-delimited field 6 (`bytes data`) of a foxglove.PointCloud.
function cloudPoints(bytes) {
  let i = 0;
  const varint = () => {
    let v = 0, shift = 0, b;
    do {
      b = bytes[i++];
      v += (b & 0x7f) * 2 ** shift;
      shift += 7;
    } while (b & 0x80);
    return v;
  };
  while (i < bytes.length) {
    const key = varint();
    const field = Math.floor(key / 8), wire = key & 7;
    if (wire === 2) {
      const len = varint();
      if (field === 6) return len / 12;
      i += len;
    } else if (wire === 0) varint();
    else if (wire === 5) i += 4;
    else if (wire === 1) i += 8;
    else return null;
  }
  return 0;
}

const topics = {};
const bySubscription = new Map();
let firstReference = null;
let firstCloudPoints = null;

const main = connect((client, channels) => {
  for (const ch of channels) {
    topics[ch.topic] = { schema: ch.schemaName, encoding: ch.encoding, count: 0 };
    bySubscription.set(client.subscribe(ch.id), ch.topic);
  }
});
main.client.on("message", ({ subscriptionId, data }) => {
  const topic = bySubscription.get(subscriptionId);
  if (!topic) return;
  topics[topic].count += 1;
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  if (topic === "/sepf/reference" && firstReference === null) {
    firstReference = JSON.parse(new TextDecoder().decode(bytes));
  }
  if (topic.startsWith("/sepf/cloud/") && firstCloudPoints === null) {
    firstCloudPoints = cloudPoints(bytes);
  }
});

let stalled = null;
if (stall) {
  stalled = connect((client, channels, ws) => {
    for (const ch of channels) client.subscribe(ch.id);
    // Never read again: the kernel's buffers fill, then the server's
    // queue for this client.
    setTimeout(() => ws._socket?.pause(), 50);
  });
}

setTimeout(() => {
  console.log(JSON.stringify({ topics, firstReference, firstCloudPoints, stalled: stall }));
  main.client.close();
  if (stalled) stalled.ws.terminate();
  process.exit(0);
}, seconds * 1000);
