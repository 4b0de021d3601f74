// Screenshots of a page in headless Chromium (Playwright driving Debian's /usr/bin/chromium),
// taken in one browser session so a live page keeps its state between them:
//   node screenshot.mjs URL OUT.png [OUT2.png:WAIT_FILE ...]
// The first is taken once the page has rendered; each further one once WAIT_FILE exists (a
// script creates it when the moment comes, e.g. when a run streaming into the page has ended).
// Rerun's web viewer draws on a WebGL canvas (SwiftShader without a GPU), so "rendered" means:
// the canvas is there and the page has stopped saying it is loading, then a settle delay.
// PLAYWRIGHT: the playwright-core entry point (it lives in a cache outside the clone).
const { chromium } = await import(process.env.PLAYWRIGHT || "playwright-core");

const [url, ...shots] = process.argv.slice(2);
if (!url || shots.length === 0) {
  console.error("usage: node screenshot.mjs URL OUT.png [OUT2.png:WAIT_FILE ...]");
  process.exit(2);
}
const settle = Number(process.env.SETTLE_MS || 8000);
const timeout = Number(process.env.WAIT_S || 900) * 1000;
const { existsSync } = await import("node:fs");
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
  args: [
    "--no-sandbox", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader", "--ignore-gpu-blocklist",
  ],
});
try {
  const page = await browser.newPage({ viewport: { width: 1600, height: 1000 } });
  await page.goto(url, { waitUntil: "load", timeout: 120000 });
  await page.waitForFunction(
    () => document.querySelector("canvas") && !document.body.innerText.includes("Loading"),
    null,
    { timeout: 120000, polling: 500 },
  );
  for (const shot of shots) {
    const [out, waitFile] = shot.split(":");
    if (waitFile) {
      const started = Date.now();
      while (!existsSync(waitFile)) {
        if (Date.now() - started > timeout) throw new Error(`${waitFile} did not appear`);
        await sleep(500);
      }
    }
    await sleep(settle);
    await page.screenshot({ path: out });
    console.log(`screenshot: ${out}`);
  }
} finally {
  await browser.close();
}
