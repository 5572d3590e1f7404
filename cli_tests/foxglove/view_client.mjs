// A viewer of `vlaguard ... --view`, built on the Foxglove WebSocket
// protocol's own client (@foxglove/ws-protocol) and protobufjs, decoding
// every message under the schema its channel advertises. Run by
// cli_tests/view.rs; prints one JSON line with what it saw.
//
//   node view_client.mjs watch URL CAMERA_TOPIC WIDTHxHEIGHT ROBOT TIMEOUT_S
//       subscribes to CAMERA_TOPIC, /ROBOT/scores and /log; exits 0 once it
//       decoded an image of WIDTHxHEIGHT rgb8, ROBOT's scores, and ROBOT
//       quarantined (in its scores and in a verdict log line); 1 on timeout.
//   node view_client.mjs stall URL SECONDS
//       subscribes to every channel and never reads (its socket paused).
//   node view_client.mjs leave URL
//       subscribes to every channel and disconnects on the first message.
//   node view_client.mjs all URL
//       subscribes to every channel and reads until the server closes
//       (scripts/view_cost.sh: what a Foxglove app with every panel costs).
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

const { FoxgloveClient } = wsProtocol;

const [mode, url, ...rest] = process.argv.slice(2);
// The SDK's server speaks the protocol under this subprotocol name.
const ws = new WebSocket(url, ["foxglove.sdk.v1"]);
const client = new FoxgloveClient({ ws });
const report = (obj, code) => {
  console.log(JSON.stringify(obj));
  process.exit(code);
};
client.on("error", (e) => console.error(`client error: ${e}`));
let seen = { mode };
client.on("close", (event) => {
  if (mode !== "leave") report({ ...seen, error: `the server closed the connection (${event?.code} ${event?.reason})` }, 1);
});

function decoder(channel) {
  if (channel.encoding === "json") {
    const text = new TextDecoder();
    return (view) => JSON.parse(text.decode(view));
  }
  if (channel.encoding === "protobuf") {
    const set = descriptor.FileDescriptorSet.decode(Buffer.from(channel.schema, "base64"));
    const type = protobuf.Root.fromDescriptor(set).lookupType(channel.schemaName);
    return (view) => type.decode(new Uint8Array(view.buffer, view.byteOffset, view.byteLength));
  }
  throw new Error(`channel ${channel.topic}: encoding ${channel.encoding} not decoded here`);
}

if (mode === "stall") {
  const seconds = Number(rest[0]);
  client.on("advertise", (channels) => {
    for (const c of channels) client.subscribe(c.id);
    // Never read again: the server's queue for this client fills.
    setTimeout(() => ws._socket.pause(), 200);
  });
  setTimeout(() => report({ mode, stalled_s: seconds }, 0), seconds * 1000);
} else if (mode === "all") {
  seen = { mode, messages: 0, bytes: 0 };
  client.on("advertise", (channels) => {
    for (const c of channels) client.subscribe(c.id);
  });
  client.on("message", ({ data }) => {
    seen.messages += 1;
    seen.bytes += data.byteLength;
  });
  client.on("close", () => report(seen, 0));
} else if (mode === "leave") {
  client.on("advertise", (channels) => {
    for (const c of channels) client.subscribe(c.id);
  });
  client.on("message", () => {
    ws.terminate();
    report({ mode, left: true }, 0);
  });
  setTimeout(() => report({ mode, error: "no message before leaving" }, 1), 60000);
} else if (mode === "watch") {
  const [camera, size, robot, timeout] = rest;
  const [width, height] = size.split("x").map(Number);
  const scoresTopic = `/${robot}/scores`;
  const subs = new Map();
  seen = { mode, image: null, scores: 0, quarantined_tick: null, log_quarantined: null, statuses: [] };
  const done = () => seen.image && seen.scores > 0 && seen.quarantined_tick !== null && seen.log_quarantined;
  client.on("advertise", (channels) => {
    for (const c of channels) {
      if ([camera, scoresTopic, "/log"].includes(c.topic)) {
        subs.set(client.subscribe(c.id), { topic: c.topic, schema: c.schemaName, decode: decoder(c) });
      }
    }
  });
  client.on("message", ({ subscriptionId, data }) => {
    const sub = subs.get(subscriptionId);
    if (!sub) return;
    const msg = sub.decode(data);
    if (sub.topic === camera) {
      const bytes = msg.data.length;
      if (msg.width === width && msg.height === height && msg.encoding === "rgb8" && bytes === width * height * 3) {
        seen.image = { topic: camera, schema: sub.schema, width: msg.width, height: msg.height, bytes };
      } else {
        seen.other_image = { width: msg.width, height: msg.height, encoding: msg.encoding, bytes };
      }
    } else if (sub.topic === scoresTopic) {
      seen.scores += 1;
      if (!seen.statuses.includes(msg.status)) seen.statuses.push(msg.status);
      if (msg.status === "Quarantined" && seen.quarantined_tick === null) seen.quarantined_tick = msg.tick;
    } else if (sub.topic === "/log" && msg.message.startsWith(`${robot}: `) && msg.message.includes("-> Quarantined")) {
      seen.log_quarantined = msg.message;
    }
    if (done()) report(seen, 0);
  });
  setTimeout(() => report(seen, 1), Number(timeout) * 1000);
} else {
  report({ error: `unknown mode ${mode}` }, 2);
}
