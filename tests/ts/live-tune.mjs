// `rt-runner run --live --live-tune` driven by the real Foxglove client:
// @foxglove/ws-protocol's FoxgloveClient over `ws`.
//
// Subscribes to /params and /bench/status, and once /bench/status shows the `active`
// phase, sends each step of PLAN (a JSON array of {"after_s": s, "parameters":
// [{"name", "value"}]}) as one setParameters request at `after_s` seconds after that,
// each with its own request id. Prints one JSON object when the server closes or LIMIT_S
// passes:
//   {"statuses": [{level, message}], "answers": {id: {name: value}},
//    "params": [json of /params], "initial": {name: value}, "closed": bool}
//
// usage: node live-tune.mjs URL PLAN_JSON LIMIT_S
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const [url, planArg, limitArg] = process.argv.slice(2);
if (!url || !planArg) {
  console.error("usage: node live-tune.mjs URL PLAN_JSON LIMIT_S");
  process.exit(2);
}
const plan = JSON.parse(planArg);
const limitS = Number(limitArg ?? 30);

const statuses = [];
const answers = {};
const params = [];
let initial = null;
let closed = false;
const bySub = new Map();
const decoder = new TextDecoder();
const valuesOf = (list) => Object.fromEntries(list.map((p) => [p.name, p.value]));

let finished = false;
function finish() {
  if (finished) return;
  finished = true;
  process.stdout.write(
    JSON.stringify({ statuses, answers, params, initial, closed }) + "\n",
    () => process.exit(0),
  );
}

function connect(attempt) {
  // The SDK's server speaks foxglove.sdk.v1; the npm client's own name is offered too.
  const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
  ws.on("error", () => {});
  const client = new FoxgloveClient({ ws });
  let opened = false;
  let activeSeen = false;
  client.on("open", () => {
    opened = true;
    client.getParameters([], "initial");
  });
  client.on("advertise", (chans) => {
    for (const ch of chans) {
      if (ch.topic === "/params" || ch.topic === "/bench/status") {
        bySub.set(client.subscribe(ch.id), ch.topic);
      }
    }
  });
  client.on("status", (s) => statuses.push({ level: s.level, message: s.message }));
  client.on("parameterValues", (m) => {
    if (m.id === "initial") initial = valuesOf(m.parameters);
    else if (m.id !== undefined) answers[m.id] = valuesOf(m.parameters);
  });
  client.on("message", ({ subscriptionId, data }) => {
    const topic = bySub.get(subscriptionId);
    const v = JSON.parse(decoder.decode(data));
    if (topic === "/params") params.push(v);
    if (topic === "/bench/status" && v.phase === "active" && !activeSeen) {
      activeSeen = true;
      plan.forEach((step, i) => {
        setTimeout(() => client.setParameters(step.parameters, `step${i}`), step.after_s * 1000);
      });
    }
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
