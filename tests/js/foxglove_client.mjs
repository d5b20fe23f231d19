// Test client of `vfa-ground live` (tests/test_ground_foxglove_live.py, docs/foxglove.md): the Foxglove
// WebSocket protocol's own client library, as a viewer uses it.
//
//   node foxglove_client.mjs --url ws://127.0.0.1:8765 [--topic vfa/fsw/control] [--count 50] [--timeout 10]
//
// Connects with FoxgloveClient (@foxglove/ws-protocol) over the `ws` package, subscribes to the
// topic, decodes --count messages with protobufjs from the FileDescriptorSet the server advertised
// (protobufjs/ext/descriptor), and prints one JSON line: {"ok", "count", "last_sim_time_us", ...}.
// Exit 0 when --count messages were decoded within --timeout seconds, 1 otherwise.
//
// The foxglove-sdk 0.30 server accepts the subprotocols foxglove.sdk.v1 and foxglove.sdk.v1.1, not
// FoxgloveClient.SUPPORTED_SUBPROTOCOL (foxglove.websocket.v1, refused with HTTP 400);
// foxglove.sdk.v1 keeps the advertise format this client library parses (schema inline per channel).
import wsProtocol from "@foxglove/ws-protocol";   // CommonJS: no named exports in node's ESM
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;
const SUBPROTOCOL = "foxglove.sdk.v1";

function parseArgs(argv) {
  const args = { url: "ws://127.0.0.1:8765", topic: "vfa/fsw/control", count: 50, timeout: 10 };
  for (let i = 0; i < argv.length; i += 2) {
    const name = argv[i].replace(/^--/, "");
    if (!(name in args) || i + 1 >= argv.length) {
      throw new Error(`unknown or incomplete option ${argv[i]}`);
    }
    args[name] = typeof args[name] === "number" ? Number(argv[i + 1]) : argv[i + 1];
  }
  return args;
}

function finish(result) {
  process.stdout.write(JSON.stringify(result) + "\n");
  process.exit(result.ok ? 0 : 1);
}

const args = parseArgs(process.argv.slice(2));
const result = { ok: false, url: args.url, topic: args.topic, subprotocol: null, server_name: null,
                 schema_name: null, count: 0, last_sim_time_us: null, sim_time_non_decreasing: true,
                 log_time_minus_sim_time_ns: [], error: null };
const timer = setTimeout(() => { result.error = `timeout after ${args.timeout} s`; finish(result); },
                         args.timeout * 1000);

const ws = new WebSocket(args.url, [SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
let subscription = null;
let type = null;
let previous = null;
const offsets = new Set();

client.on("open", () => { result.subprotocol = ws.protocol; });
client.on("error", (error) => { result.error = String(error?.message ?? error); });
client.on("close", () => { if (!result.ok) { result.error ??= "connection closed"; finish(result); } });
client.on("serverInfo", (info) => { result.server_name = info.name; });
client.on("advertise", (channels) => {
  if (subscription !== null) return;
  const channel = channels.find((c) => c.topic === args.topic);
  if (channel === undefined) return;
  if (channel.encoding !== "protobuf" || channel.schemaEncoding !== "protobuf") {
    result.error = `channel ${channel.topic}: encoding ${channel.encoding}, schema ${channel.schemaEncoding}`;
    finish(result);
  }
  const set = descriptor.FileDescriptorSet.decode(Buffer.from(channel.schema, "base64"));
  const root = protobuf.Root.fromDescriptor(set);
  type = root.lookupType(channel.schemaName);
  result.schema_name = channel.schemaName;
  subscription = client.subscribe(channel.id);
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  if (subscriptionId !== subscription) return;
  const message = type.decode(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
  // Root.fromDescriptor keeps the .proto field names; a uint64 decodes to a Long (package long)
  const simTimeUs = BigInt(message.sim_time_us.toString());
  if (previous !== null && simTimeUs < previous) result.sim_time_non_decreasing = false;  // a late sample: equal times
  previous = simTimeUs;
  offsets.add((timestamp - simTimeUs * 1000n).toString());
  result.count += 1;
  result.last_sim_time_us = Number(simTimeUs);
  if (result.count >= args.count) {
    clearTimeout(timer);
    result.ok = result.sim_time_non_decreasing;
    result.log_time_minus_sim_time_ns = [...offsets];
    client.close();
    finish(result);
  }
});
