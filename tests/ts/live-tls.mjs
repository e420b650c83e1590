// The real Foxglove client against `rt-runner run --live --live-tls-cert … --live-tls-key …`:
// @foxglove/ws-protocol's FoxgloveClient over `ws`, on wss:// trusting only the test's CA
// (Node's own TLS stack, not the runner's).
//
// Connects (retrying while the run starts) with the CA in CA_FILE, subscribes to every
// advertised channel and records each message (topic, JSON). Once the first advertisement
// has arrived, a second connection that does not trust the CA (Node's default roots) is
// tried: its error code is recorded, or "opened" if it was let in; and one that trusts it
// but presents no token (the URL without its query): the HTTP status it got, or
// "opened". Prints one JSON object when the server closes or LIMIT_S passes:
//   {"channels": [topic], "messages": {topic: [json…]}, "untrusted": code,
//    "no_token": status, "closed": bool}
//
// usage: node live-tls.mjs WSS_URL CA_FILE LIMIT_S
import { readFileSync } from "node:fs";
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const [url, caFile, limitArg] = process.argv.slice(2);
if (!url || !caFile) {
  console.error("usage: node live-tls.mjs WSS_URL CA_FILE LIMIT_S");
  process.exit(2);
}
const ca = readFileSync(caFile);
const limitS = Number(limitArg ?? 30);
const protocols = ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL];

const messages = {};
const bySub = new Map();
let untrusted = null;
let noToken = null;
let untrustedTried = false;
let closed = false;
const decoder = new TextDecoder();

let finished = false;
function finish() {
  if (finished) return;
  finished = true;
  process.stdout.write(
    JSON.stringify({
      channels: Object.keys(messages),
      messages,
      untrusted,
      no_token: noToken,
      closed,
    }) + "\n",
    // Exit only once everything is written: a pipe takes 64 KiB at a time.
    () => process.exit(0),
  );
}

// A client that does not trust the runner's certificate: the handshake must fail.
function tryUntrusted() {
  untrustedTried = true;
  const ws = new WebSocket(url, protocols);
  ws.on("open", () => {
    untrusted = "opened";
    ws.close();
  });
  ws.on("error", (e) => {
    untrusted ??= e.code ?? String(e);
  });
  // Trusted, but without the token: the gate's 401, over TLS as in clear.
  const bare = new WebSocket(url.split("?")[0], protocols, { ca });
  bare.on("unexpected-response", (_req, res) => {
    noToken = res.statusCode;
    bare.terminate();
  });
  bare.on("open", () => {
    noToken = "opened";
    bare.close();
  });
  bare.on("error", () => {});
}

function connect(attempt) {
  const ws = new WebSocket(url, protocols, { ca });
  ws.on("error", () => {});
  const client = new FoxgloveClient({ ws });
  let opened = false;
  client.on("open", () => {
    opened = true;
  });
  client.on("advertise", (chans) => {
    for (const ch of chans) {
      messages[ch.topic] ??= [];
      bySub.set(client.subscribe(ch.id), ch.topic);
    }
    if (!untrustedTried) tryUntrusted();
  });
  client.on("message", ({ subscriptionId, data }) => {
    const topic = bySub.get(subscriptionId);
    messages[topic].push(JSON.parse(decoder.decode(data)));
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
