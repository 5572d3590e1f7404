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
//   node view_client.mjs seek URL
//       against `replay --view`: pauses on the first message and counts
//       what comes in the next second (after 0.4 s for what was in flight),
//       then seeks to 60% of the recording and plays: exits 0 once a
//       message from past that time comes within 2 s, 1 otherwise.
//   node view_client.mjs all URL
//       subscribes to every channel and reads until the server closes
//       (scripts/view_cost.sh: what a Foxglove app with every panel costs);
//       says which names wrote to the log.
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
} else if (mode === "seek") {
  const ns = (t) => BigInt(t.sec) * 1000000000n + BigInt(t.nsec);
  let range = null;
  client.on("serverInfo", (info) => {
    if (info.dataStartTime && info.dataEndTime) range = [ns(info.dataStartTime), ns(info.dataEndTime)];
  });
  // The protocol's playback control request (opcode 3), which this client version cannot send itself.
  const control = (command, seekNs, id) => {
    const idBytes = Buffer.from(id);
    const b = Buffer.alloc(1 + 1 + 4 + 1 + 8 + 4 + idBytes.length);
    let o = b.writeUInt8(3, 0);
    o = b.writeUInt8(command, o);
    o = b.writeFloatLE(1.0, o);
    o = b.writeUInt8(seekNs === null ? 0 : 1, o);
    o = b.writeBigUInt64LE(seekNs ?? 0n, o);
    o = b.writeUInt32LE(idBytes.length, o);
    idBytes.copy(b, o);
    ws.send(b);
  };
  seen = { mode, first: null, paused_messages: null, seek_to: null, after_seek: null, seek_ms: null };
  let phase = "playing";
  let pausedCount = 0;
  let seekAt = 0;
  client.on("advertise", (channels) => {
    for (const c of channels) client.subscribe(c.id);
  });
  client.on("message", ({ timestamp }) => {
    if (phase === "playing") {
      phase = "pausing";
      seen.first = String(timestamp);
      control(1, null, "pause");
      setTimeout(() => {
        phase = "paused";
        setTimeout(() => {
          seen.paused_messages = pausedCount;
          if (!range) report({ ...seen, error: "no data range in the server's info" }, 1);
          const to = range[0] + ((range[1] - range[0]) * 6n) / 10n;
          seen.seek_to = String(to);
          phase = "seeking";
          seekAt = Date.now();
          control(0, to, "seek");
        }, 1000);
      }, 400);
    } else if (phase === "paused") {
      pausedCount += 1;
    } else if (phase === "seeking" && BigInt(seen.seek_to) <= timestamp) {
      seen.after_seek = String(timestamp);
      seen.seek_ms = Date.now() - seekAt;
      // "At once" against recorded speed, not a fixed bound: played on from
      // the first message, the sought one would be this far away (a loaded
      // machine took 2.7 s for a seek that saved 16).
      seen.recorded_ms = Number((BigInt(seen.seek_to) - BigInt(seen.first)) / 1000000n);
      report(seen, seen.paused_messages === 0 && seen.seek_ms < seen.recorded_ms / 2 ? 0 : 1);
    }
  });
  setTimeout(() => report({ ...seen, error: "timed out" }, 1), 30000);
} else if (mode === "all") {
  // Counts everything; decodes the log, and reports which names wrote to it.
  seen = { mode, messages: 0, bytes: 0, log_names: [] };
  const logs = new Map();
  client.on("advertise", (channels) => {
    for (const c of channels) {
      const id = client.subscribe(c.id);
      if (c.topic === "/log") logs.set(id, decoder(c));
    }
  });
  client.on("message", ({ subscriptionId, data }) => {
    seen.messages += 1;
    seen.bytes += data.byteLength;
    const decode = logs.get(subscriptionId);
    if (decode) {
      const { name } = decode(data);
      if (!seen.log_names.includes(name)) seen.log_names.push(name);
    }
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
