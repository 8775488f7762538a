// A screenshot of the Rerun web viewer showing a log, taken with headless
// Chromium: serves LOG with `teapluck-replay --web` on fixed ports, opens the
// viewer in Chromium (software WebGL, no network beyond 127.0.0.1), waits for
// it to draw, saves a PNG, and stops both (SIGTERM to teapluck-replay, which
// stops its `rerun --serve-web` child).
//
//   node --experimental-websocket benchmarks/web_screenshot.mjs LOG.mcap OUT.png \
//        [--wait-s 40] [--size 1600x1000] [--replay .venv/bin/teapluck-replay]
//
// Needs `chromium` (apt-get install -y chromium) and Node 20's built-in
// WebSocket (the flag above); no npm packages.
import { spawn } from "node:child_process";
import { mkdtempSync, readFileSync, rmSync, writeFileSync } from "node:fs";
import { createServer as createHttpServer } from "node:http";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { createServer } from "node:net";

const args = process.argv.slice(2);
const opt = (name, dflt) => {
  const i = args.indexOf(name);
  if (i < 0) return dflt;
  const v = args[i + 1];
  args.splice(i, 2);
  return v;
};
const waitS = Number(opt("--wait-s", "40"));
const [w, h] = opt("--size", "1600x1000").split("x").map(Number);
const replay = opt("--replay", ".venv/bin/teapluck-replay");
const query = opt("--query", null); // replaces the printed URL's query (trying viewer URL forms)
// --rrd FILE: the viewer loads FILE (teapluck-replay --save of the same log) over HTTP from here instead of
// the gRPC proxy: in headless Chromium the viewer never tried the proxy URL (benchmarks/README.md)
const rrd = opt("--rrd", null);
const [log, out] = args;
if (!log || !out) {
  console.error("usage: node --experimental-websocket benchmarks/web_screenshot.mjs LOG.mcap OUT.png [--wait-s S]");
  process.exit(2);
}

const freePort = () => new Promise((resolve) => {
  const s = createServer().listen(0, "127.0.0.1", () => { const p = s.address().port; s.close(() => resolve(p)); });
});
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

function waitForLine(proc, stream, re, what, timeoutS = 300) {
  return new Promise((resolve, reject) => {
    let buf = "";
    const timer = setTimeout(() => reject(new Error(`${what}: nothing after ${timeoutS} s:\n${buf}`)), timeoutS * 1000);
    proc[stream].on("data", (d) => {
      buf += d.toString();
      const m = buf.match(re);
      if (m) { clearTimeout(timer); resolve(m); }
    });
    proc.on("exit", (code) => { clearTimeout(timer); reject(new Error(`${what} exited (${code}):\n${buf}`)); });
  });
}

const [webPort, grpcPort, cdpPort] = [await freePort(), await freePort(), await freePort()];
const server = spawn(replay, ["--web", "--web-port", String(webPort), "--grpc-port", String(grpcPort), log],
  { stdio: ["ignore", "pipe", "inherit"] });
const profile = mkdtempSync(join(tmpdir(), "teapluck-chromium-"));
let browser = null;
let files = null;
try {
  const [, url] = await waitForLine(server, "stdout", /web viewer: (\S+)[\s\S]*serving on/, "teapluck-replay --web");
  let page = query === null ? url : url.split("?")[0] + query.replaceAll("{grpc}", String(grpcPort));
  if (rrd) {
    const body = readFileSync(rrd);
    const rrdPort = await freePort();
    files = createHttpServer((req, res) => {
      res.writeHead(200, { "Content-Type": "application/octet-stream", "Access-Control-Allow-Origin": "*" });
      res.end(body);
    }).listen(rrdPort, "127.0.0.1");
    page = url.split("?")[0] + "?url=" + encodeURIComponent(`http://127.0.0.1:${rrdPort}/log.rrd`);
  }
  console.log(`serving ${log}: ${page}`);
  browser = spawn("chromium", [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
    "--disable-sync", "--no-first-run", `--user-data-dir=${profile}`, "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader", `--window-size=${w},${h}`, `--remote-debugging-port=${cdpPort}`,
    "--remote-debugging-address=127.0.0.1", "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1, EXCLUDE localhost",
    "about:blank",
  ], { stdio: ["ignore", "ignore", "pipe"] });
  const [, wsUrl] = await waitForLine(browser, "stderr", /DevTools listening on (ws:\S+)/, "chromium", 60);
  const ws = new WebSocket(wsUrl);
  await new Promise((r, j) => { ws.onopen = r; ws.onerror = j; });
  let id = 0;
  const pending = new Map();
  const urls = new Map();
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.method === "Runtime.exceptionThrown" || (msg.method === "Runtime.consoleAPICalled"
        && ["error", "warning"].includes(msg.params.type))) {  // the viewer's own complaints
      const text = msg.params.exceptionDetails?.text ?? msg.params.args?.map((a) => a.value ?? a.description).join(" ");
      console.log(`viewer ${msg.params.type ?? "exception"}: ${String(text).slice(0, 300)}`);
    }
    if (msg.method === "Network.requestWillBeSent") urls.set(msg.params.requestId, msg.params.request.url);
    if (msg.method === "Network.loadingFailed") {
      console.log(`viewer request failed: ${urls.get(msg.params.requestId)}: ${msg.params.errorText}`
        + (msg.params.corsErrorStatus ? ` (CORS: ${JSON.stringify(msg.params.corsErrorStatus)})` : ""));
    }
    if (msg.id && pending.has(msg.id)) {
      const { resolve, reject } = pending.get(msg.id);
      pending.delete(msg.id);
      msg.error ? reject(new Error(JSON.stringify(msg.error))) : resolve(msg.result);
    }
  };
  const send = (method, params = {}, sessionId) => new Promise((resolve, reject) => {
    pending.set(++id, { resolve, reject });
    ws.send(JSON.stringify({ id, method, params, ...(sessionId ? { sessionId } : {}) }));
  });
  const { targetId } = await send("Target.createTarget", { url: "about:blank" });
  const { sessionId } = await send("Target.attachToTarget", { targetId, flatten: true });
  await send("Emulation.setDeviceMetricsOverride", { width: w, height: h, deviceScaleFactor: 1, mobile: false }, sessionId);
  await send("Page.enable", {}, sessionId);
  await send("Runtime.enable", {}, sessionId);
  await send("Network.enable", {}, sessionId);
  await send("Page.navigate", { url: page }, sessionId);
  console.log(`waiting ${waitS} s for the viewer to load and draw`);
  await sleep(waitS * 1000);
  const { data } = await send("Page.captureScreenshot", { format: "png" }, sessionId);
  writeFileSync(out, Buffer.from(data, "base64"));
  console.log(`saved ${out} (${Math.round(Buffer.from(data, "base64").length / 1024)} KB)`);
  ws.close();
} finally {
  if (browser) browser.kill("SIGTERM");
  if (files) files.close();
  server.kill("SIGTERM");
  await new Promise((r) => (server.exitCode !== null ? r() : server.on("exit", r)));
  rmSync(profile, { recursive: true, force: true });
}
