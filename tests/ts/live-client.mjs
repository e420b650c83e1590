// The real Foxglove client against `rt-runner run --live`: @foxglove/ws-protocol's
// FoxgloveClient (what Foxglove's own app is built on), over `ws`.
//
// Subscribes to every advertised channel, records each message (topic, JSON), calls the
// `/bench/stop` service after STOP_AFTER_S seconds of `active` phase (0: never), and
// prints one JSON object when the server closes or LIMIT_S passes:
//   {"channels": {topic: schemaName}, "messages": {topic: [json…]}, "services": [names],
//    "stop_response": json|null, "closed": bool}
//
// usage: node live-client.mjs URL STOP_AFTER_S LIMIT_S
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const [url, stopAfterArg, limitArg] = process.argv.slice(2);
if (!url) {
  console.error("usage: node live-client.mjs URL STOP_AFTER_S LIMIT_S");
  process.exit(2);
}
const stopAfterS = Number(stopAfterArg ?? 0);
const limitS = Number(limitArg ?? 30);

const channels = {};
const byId = new Map();
const bySub = new Map();
const messages = {};
const services = new Map();
let stopResponse = null;
let activeSince = null;
let stopSent = false;
let closed = false;
const decoder = new TextDecoder();

let finished = false;
function finish() {
  if (finished) return;
  finished = true;
  process.stdout.write(
    JSON.stringify({
      channels,
      messages,
      services: [...services.keys()],
      stop_response: stopResponse,
      closed,
    }) + "\n",
    // Exit only once everything is written: a pipe takes 64 KiB at a time.
    () => process.exit(0),
  );
}

function connect(attempt) {
  // The SDK's server speaks foxglove.sdk.v1; the npm client's own name is offered too.
  const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
  ws.on("error", () => {});
  const client = new FoxgloveClient({ ws });
  let opened = false;
  client.on("open", () => {
    opened = true;
  });
  client.on("advertise", (chans) => {
    for (const ch of chans) {
      channels[ch.topic] = ch.schemaName;
      byId.set(ch.id, ch.topic);
      messages[ch.topic] ??= [];
      bySub.set(client.subscribe(ch.id), ch.topic);
    }
  });
  client.on("advertiseServices", (svcs) => {
    for (const s of svcs) services.set(s.name, s.id);
  });
  client.on("message", ({ subscriptionId, data }) => {
    const topic = bySub.get(subscriptionId);
    const v = JSON.parse(decoder.decode(data));
    messages[topic].push(v);
    if (topic === "/bench/status" && v.phase === "active" && activeSince === null) {
      activeSince = Date.now();
    }
    if (
      stopAfterS > 0 &&
      !stopSent &&
      activeSince !== null &&
      Date.now() - activeSince >= stopAfterS * 1000 &&
      services.has("/bench/stop")
    ) {
      stopSent = true;
      client.sendServiceCallRequest({
        serviceId: services.get("/bench/stop"),
        callId: 1,
        encoding: "json",
        data: new DataView(new TextEncoder().encode("{}").buffer),
      });
    }
  });
  client.on("serviceCallResponse", (resp) => {
    stopResponse = JSON.parse(decoder.decode(resp.data));
  });
  client.on("close", () => {
    if (!opened && attempt < 100) {
      setTimeout(() => connect(attempt + 1), 100);
      return;
    }
    closed = true;
    finish();
  });
}

setTimeout(finish, limitS * 1000);
connect(0);
