// A Foxglove WebSocket client made of Foxglove's own libraries (@foxglove/ws-protocol for the
// protocol, @foxglove/rosmsg + @foxglove/rosmsg2-serialization for ros2msg/CDR, protobufjs for
// the scene's protobuf schema), driven by reckon's end-to-end test of reckon-foxglove.
//
// node foxglove_client.mjs --url ws://127.0.0.1:PORT --topics a,b,c [--count 50]
//                          [--publish off|on] [--timeout-s 40]
// node foxglove_client.mjs --url ws://127.0.0.1:PORT --watch-s 30 [--report FILE]
//
// node foxglove_client.mjs --url ws://127.0.0.1:PORT --snapshot-svg FILE [--snapshot-s 2]
//
// With --snapshot-svg: the 3D scene seen from above after that long, drawn as SVG from the
// decoded /scene and /tf messages (the README's picture).
//
// With --watch-s: a viewer for the benchmarks, subscribed to every channel for that long,
// counting messages and bytes (nothing decoded), then the JSON count.
//
// Prints one JSON object on stdout: what the server advertised, what was decoded, the status
// messages the server sent, and (with --publish) the simulated robot's true heading seen on
// /sim/truth before and after the setpoints it sent.

import { createRequire } from "node:module";

// These packages are CommonJS.
const require = createRequire(import.meta.url);
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const { parse } = require("@foxglove/rosmsg");
const { MessageReader, MessageWriter } = require("@foxglove/rosmsg2-serialization");
const WebSocket = require("ws");
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");

function option(name, fallback) {
  const index = process.argv.indexOf(`--${name}`);
  return index >= 0 ? process.argv[index + 1] : fallback;
}

const url = option("url");
const wanted = (option("topics", "") || "").split(",").filter((t) => t.length > 0);
const count = Number(option("count", "50"));
const publish = option("publish", "");
const watchS = Number(option("watch-s", "0"));
const timeoutMs = Math.max(Number(option("timeout-s", "40")), watchS + 10) * 1000;

const result = {
  server: null,
  channels: {},
  missing: [],
  fused: { decoded: 0, sequences: [], consecutive: false, schemaName: null },
  scene: { received: 0, entities: [] },
  tf: { received: 0, children: [] },
  headingError: { received: 0, last: null },
  log: { received: 0 },
  statuses: [],
  truth: { before_deg: null, after_deg: null, max_change_after_nan_deg: null },
  published: 0,
  errors: [],
};

const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));
const deadline = Date.now() + timeoutMs;

// The Foxglove SDK's server (0.30) names the ws-protocol spec's v1 `foxglove.sdk.v1`; the
// client library offers `foxglove.websocket.v1`. Offer both, as Foxglove's app does.
const SDK_SUBPROTOCOL = "foxglove.sdk.v1";
const client = new FoxgloveClient({
  ws: new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL, SDK_SUBPROTOCOL]),
});
const channelsById = new Map();
const readers = new Map();
const handlers = new Map();
let truthYawDeg = null;

function toJson(value) {
  return JSON.stringify(value, (_, v) => (typeof v === "bigint" ? Number(v) : v));
}

function finish(code) {
  done = true;
  try {
    client.close();
  } catch {}
  process.stdout.write(toJson(result) + "\n");
  const reportPath = option("report", "");
  if (reportPath) require("node:fs").writeFileSync(reportPath, toJson(result) + "\n");
  process.exit(code);
}

setTimeout(() => {
  result.errors.push("watchdog: the client ran out of time");
  finish(2);
}, timeoutMs + 5000).unref();

let done = false;
client.on("error", (error) => result.errors.push(`websocket: ${error?.message ?? error}`));
client.on("close", (event) => {
  if (!done) {
    result.errors.push(`the server closed the connection (${event?.code ?? "?"} ${event?.reason ?? ""})`);
    finish(1);
  }
});
client.on("serverInfo", (info) => {
  result.server = {
    name: info.name,
    capabilities: info.capabilities,
    supportedEncodings: info.supportedEncodings ?? [],
  };
});
client.on("status", (status) => result.statuses.push({ level: status.level, message: status.message }));
client.on("advertise", (channels) => {
  for (const channel of channels) {
    channelsById.set(channel.id, channel);
    result.channels[channel.topic] = {
      encoding: channel.encoding,
      schemaName: channel.schemaName,
      schemaEncoding: channel.schemaEncoding,
      hasSchema: channel.schema.length > 0,
    };
  }
});
client.on("message", ({ subscriptionId, data }) => {
  const handler = handlers.get(subscriptionId);
  if (handler) {
    try {
      handler(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
    } catch (error) {
      result.errors.push(`decoding: ${error.message}`);
    }
  }
});

function channelOf(topic) {
  for (const channel of channelsById.values()) {
    if (channel.topic === topic) return channel;
  }
  return null;
}

function ros2Reader(channel) {
  if (!readers.has(channel.id)) {
    readers.set(channel.id, new MessageReader(parse(channel.schema, { ros2: true })));
  }
  return readers.get(channel.id);
}

function subscribe(topic, onMessage) {
  const channel = channelOf(topic);
  if (!channel) {
    result.errors.push(`no channel for ${topic}`);
    return;
  }
  const id = client.subscribe(channel.id);
  handlers.set(id, (bytes) => onMessage(bytes, channel));
}

async function until(condition, ms) {
  const end = Math.min(Date.now() + ms, deadline);
  while (Date.now() < end) {
    if (condition()) return true;
    await sleep(20);
  }
  return condition();
}

const yawDeg = (yawRad) => (yawRad * 180) / Math.PI;
const wrapDeg = (deg) => ((((deg + 180) % 360) + 360) % 360) - 180;

async function watchEverything() {
  await until(() => channelsById.size > 0, 10000);
  await sleep(500);
  const counts = { messages: 0, bytes: 0, channels: channelsById.size, seconds: watchS };
  for (const channel of channelsById.values()) {
    const id = client.subscribe(channel.id);
    handlers.set(id, (bytes) => {
      counts.messages += 1;
      counts.bytes += bytes.byteLength;
    });
  }
  await sleep(watchS * 1000);
  result.watch = counts;
  finish(0);
}

/** The scene from above: trajectories, the robot at its transform, the compass arrow. */
function sceneSvg(entities, pose) {
  const lines = [];
  const points = [];
  for (const entity of entities.values()) {
    for (const line of entity.lines ?? []) {
      const color = line.color ?? { r: 0.5, g: 0.5, b: 0.5 };
      const xy = (line.points ?? []).map((p) => [p.x ?? 0, p.y ?? 0]);
      points.push(...xy);
      lines.push({ id: entity.id, color, xy });
    }
  }
  points.push([pose.x, pose.y]);
  const xs = points.map((p) => p[0]);
  const ys = points.map((p) => p[1]);
  const margin = 0.6;
  const minX = Math.min(...xs) - margin;
  const maxX = Math.max(...xs) + margin;
  const minY = Math.min(...ys) - margin;
  const maxY = Math.max(...ys) + margin;
  const scale = 800 / Math.max(maxX - minX, maxY - minY);
  const width = Math.round((maxX - minX) * scale);
  const height = Math.round((maxY - minY) * scale);
  const X = (x) => ((x - minX) * scale).toFixed(1);
  const Y = (y) => ((maxY - y) * scale).toFixed(1);
  const rgb = (c) =>
    `rgb(${Math.round((c.r ?? 0) * 255)},${Math.round((c.g ?? 0) * 255)},${Math.round((c.b ?? 0) * 255)})`;
  const out = [
    `<svg xmlns="http://www.w3.org/2000/svg" width="${width}" height="${height + 64}" viewBox="0 0 ${width} ${height + 64}" font-family="sans-serif" font-size="14">`,
    `<rect width="100%" height="100%" fill="#15171c"/>`,
  ];
  for (let gx = Math.ceil(minX); gx <= maxX; gx++)
    out.push(`<line x1="${X(gx)}" y1="0" x2="${X(gx)}" y2="${height}" stroke="#2a3a55" stroke-width="1"/>`);
  for (let gy = Math.ceil(minY); gy <= maxY; gy++)
    out.push(`<line x1="0" y1="${Y(gy)}" x2="${width}" y2="${Y(gy)}" stroke="#2a3a55" stroke-width="1"/>`);
  for (const line of lines) {
    const d = line.xy.map((p) => `${X(p[0])},${Y(p[1])}`).join(" ");
    out.push(`<polyline points="${d}" fill="none" stroke="${rgb(line.color)}" stroke-width="3"/>`);
  }
  const robot = entities.get("robot");
  const body = robot?.cylinders?.[0]?.size?.x ?? 0.34;
  const deg = (pose.yaw * 180) / Math.PI;
  out.push(
    `<g transform="translate(${X(pose.x)},${Y(pose.y)}) rotate(${(-deg).toFixed(2)})">`,
    `<circle r="${((body / 2) * scale).toFixed(1)}" fill="#8c9199" fill-opacity="0.85" stroke="#dde" stroke-width="1.5"/>`,
  );
  for (const wheel of (robot?.cylinders ?? []).slice(1)) {
    const wy = wheel.pose?.position?.y ?? 0;
    const wd = wheel.size?.x ?? 0.072;
    out.push(
      `<rect x="${((-wd / 2) * scale).toFixed(1)}" y="${((-wy - 0.01) * scale).toFixed(1)}" width="${(wd * scale).toFixed(1)}" height="${(0.02 * scale).toFixed(1)}" fill="#111"/>`,
    );
  }
  for (const cube of robot?.cubes ?? []) {
    const cx = cube.pose?.position?.x ?? 0;
    out.push(
      `<rect x="${((cx - 0.025) * scale).toFixed(1)}" y="${(-0.06 * scale).toFixed(1)}" width="${(0.05 * scale).toFixed(1)}" height="${(0.12 * scale).toFixed(1)}" fill="#e63333"/>`,
    );
  }
  out.push("</g>");
  const compass = entities.get("compass")?.arrows?.[0];
  if (compass) {
    const q = compass.pose?.orientation ?? {};
    const yaw = 2 * Math.atan2(q.z ?? 0, q.w ?? 1);
    const length = (compass.shaftLength ?? compass.shaft_length ?? 0.3) + 0.08;
    const p = compass.pose?.position ?? {};
    const tipX = (p.x ?? 0) + length * Math.cos(yaw);
    const tipY = (p.y ?? 0) + length * Math.sin(yaw);
    out.push(
      `<line x1="${X(p.x ?? 0)}" y1="${Y(p.y ?? 0)}" x2="${X(tipX)}" y2="${Y(tipY)}" stroke="#f21a99" stroke-width="4"/>`,
      `<circle cx="${X(tipX)}" cy="${Y(tipY)}" r="6" fill="#f21a99"/>`,
    );
  }
  const legend = [
    ["trajectory/truth", "truth (simulator)"],
    ["trajectory/fused", "fused (EKF + compass)"],
    ["trajectory/dead_reckoning", "dead reckoning"],
  ];
  let lx = 10;
  for (const [id, label] of legend) {
    const line = lines.find((l) => l.id === id);
    if (!line) continue;
    out.push(
      `<rect x="${lx}" y="${height + 14}" width="24" height="6" fill="${rgb(line.color)}"/>`,
      `<text x="${lx + 30}" y="${height + 22}" fill="#dde">${label}</text>`,
    );
    lx += 200;
  }
  out.push(`<text x="${lx}" y="${height + 22}" fill="#f21a99">→ compass heading</text>`);
  out.push(`<text x="10" y="${height + 50}" fill="#889">grid 1 m · reckon-foxglove's /scene and /tf, decoded with Foxglove's client libraries</text>`);
  out.push("</svg>");
  return out.join("\n") + "\n";
}

async function snapshot(file, seconds) {
  await until(() => channelOf("/scene") !== null && channelOf("/tf") !== null, 10000);
  const entities = new Map();
  let pose = null;
  subscribe("/tf", (bytes, channel) => {
    const tf = ros2Reader(channel).readMessage(bytes);
    if (tf.child_frame_id === "base_link") {
      const r = tf.rotation;
      pose = { x: tf.translation.x, y: tf.translation.y, yaw: 2 * Math.atan2(r.z, r.w) };
    }
  });
  const sceneChannel = channelOf("/scene");
  const root = protobuf.Root.fromDescriptor(
    descriptor.FileDescriptorSet.decode(Buffer.from(sceneChannel.schema, "base64")),
  );
  const sceneType = root.lookupType(sceneChannel.schemaName);
  const id = client.subscribe(sceneChannel.id);
  handlers.set(id, (bytes) => {
    for (const entity of sceneType.toObject(sceneType.decode(bytes), { defaults: true }).entities) {
      entities.set(entity.id, entity);
    }
  });
  await sleep(seconds * 1000);
  if (!pose) {
    result.errors.push("no transform of base_link");
    finish(1);
  }
  require("node:fs").writeFileSync(file, sceneSvg(entities, pose));
  result.snapshot = { file, entities: [...entities.keys()] };
  finish(0);
}

async function main() {
  if (watchS > 0) return watchEverything();
  const snapshotFile = option("snapshot-svg", "");
  if (snapshotFile) return snapshot(snapshotFile, Number(option("snapshot-s", "2")));
  await until(() => wanted.every((topic) => topic in result.channels), timeoutMs);
  result.missing = wanted.filter((topic) => !(topic in result.channels));

  subscribe("/odometry/fused", (bytes, channel) => {
    const pose = ros2Reader(channel).readMessage(bytes);
    result.fused.schemaName = channel.schemaName;
    result.fused.decoded += 1;
    if (result.fused.sequences.length < count) {
      result.fused.sequences.push(pose.header.sequence);
      result.fused.lastPose = { x_m: pose.x_m, y_m: pose.y_m, yaw_rad: pose.yaw_rad };
    }
  });
  subscribe("/tf", (bytes, channel) => {
    const transform = ros2Reader(channel).readMessage(bytes);
    result.tf.received += 1;
    if (!result.tf.children.includes(transform.child_frame_id)) {
      result.tf.children.push(transform.child_frame_id);
      result.tf.parent = transform.parent_frame_id;
    }
  });
  subscribe("/odometry/heading_error", (bytes, channel) => {
    result.headingError.received += 1;
    result.headingError.last = ros2Reader(channel).readMessage(bytes);
  });
  subscribe("/daemon/events/log", () => {
    result.log.received += 1;
  });
  subscribe("/sim/truth", (bytes, channel) => {
    truthYawDeg = yawDeg(ros2Reader(channel).readMessage(bytes).yaw_rad);
  });
  const sceneChannel = channelOf("/scene");
  if (sceneChannel) {
    const root = protobuf.Root.fromDescriptor(
      descriptor.FileDescriptorSet.decode(Buffer.from(sceneChannel.schema, "base64")),
    );
    const sceneType = root.lookupType(sceneChannel.schemaName);
    const id = client.subscribe(sceneChannel.id);
    handlers.set(id, (bytes) => {
      const update = sceneType.decode(bytes);
      result.scene.received += 1;
      for (const entity of update.entities) {
        const summary = `${entity.id}@${entity.frameId ?? entity.frame_id}`;
        if (!result.scene.entities.includes(summary)) result.scene.entities.push(summary);
      }
    });
  } else {
    result.errors.push("no channel for /scene");
  }

  await until(
    () =>
      result.fused.sequences.length >= count &&
      result.scene.entities.some((e) => e.startsWith("robot@")) &&
      result.tf.received > 0 &&
      truthYawDeg !== null,
    timeoutMs,
  );
  const sequences = result.fused.sequences.map(Number);
  result.fused.consecutive =
    sequences.length >= 2 && sequences.every((s, i) => i === 0 || s === sequences[i - 1] + 1);

  if (publish === "on" || publish === "off") {
    await publishSetpoints();
  }
  finish(0);
}

function setpointBytes(writer, mode, yawRad, speed) {
  return writer.writeMessage({
    header: { sequence: 0n, acquired_ns: 0n, published_ns: 0n },
    yaw_rad: yawRad,
    speed_mm_s: speed,
    deadline_ns: 0n,
    mode,
    reserved: new Uint8Array(7),
  });
}

async function publishSetpoints() {
  // The server's own schema for the topic: what a Foxglove panel would publish with.
  const advertised = channelOf("/control/setpoint");
  if (!advertised) {
    result.errors.push("no channel for /control/setpoint");
    return;
  }
  const writer = new MessageWriter(parse(advertised.schema, { ros2: true }));
  const clientChannel = client.advertise({
    topic: "/control/setpoint",
    encoding: "cdr",
    schemaName: advertised.schemaName,
    schemaEncoding: "ros2msg",
    schema: advertised.schema,
  });
  await sleep(200);
  result.truth.before_deg = truthYawDeg;
  const target = wrapDeg(result.truth.before_deg + 90);
  result.truth.target_deg = target;
  const turnEnd = Date.now() + (publish === "on" ? 15000 : 3000);
  while (Date.now() < turnEnd && Date.now() < deadline) {
    client.sendMessage(clientChannel, setpointBytes(writer, 2, (target * Math.PI) / 180, 0));
    result.published += 1;
    await sleep(200);
    if (publish === "on" && Math.abs(wrapDeg(truthYawDeg - target)) < 3) break;
  }
  await sleep(1500);
  result.truth.after_deg = truthYawDeg;
  if (publish !== "on") return;
  // Hostile values: a NaN heading in CDR, an infinite speed, an unknown mode, a short
  // message, a JSON null (JavaScript's NaN) — each must be refused, the robot unmoved.
  const held = truthYawDeg;
  const statusesBefore = result.statuses.length;
  client.sendMessage(clientChannel, setpointBytes(writer, 2, NaN, 0));
  client.sendMessage(clientChannel, setpointBytes(writer, 1, 0, Infinity));
  client.sendMessage(clientChannel, setpointBytes(writer, 7, 0, 0));
  client.sendMessage(clientChannel, new Uint8Array([0, 1, 0, 0, 1, 2, 3]));
  const jsonChannel = client.advertise({
    topic: "/control/setpoint",
    encoding: "json",
    schemaName: "reckon_msgs/msg/HeadingSetpoint",
  });
  await sleep(200);
  client.sendMessage(
    jsonChannel,
    new TextEncoder().encode(JSON.stringify({ mode: "turn-in-place", yaw_rad: NaN })),
  );
  let maxChange = 0;
  const watchEnd = Date.now() + 2500;
  while (Date.now() < watchEnd) {
    maxChange = Math.max(maxChange, Math.abs(wrapDeg(truthYawDeg - held)));
    await sleep(50);
  }
  result.truth.max_change_after_nan_deg = maxChange;
  result.refusals = result.statuses.slice(statusesBefore).map((s) => s.message);
}

main().catch((error) => {
  result.errors.push(`client: ${error.stack ?? error}`);
  finish(1);
});
