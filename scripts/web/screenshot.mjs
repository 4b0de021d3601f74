// Takes a screenshot of a page in headless Chromium once it has rendered (Playwright driving
// Debian's /usr/bin/chromium): node screenshot.mjs URL OUT.png [WAIT_S=60] [WIDTH=1600] [HEIGHT=1000]
// Rerun's web viewer draws on a WebGL canvas (SwiftShader without a GPU), so "rendered" means:
// the canvas is there and the page has stopped saying it is loading, then a settle delay.
// PLAYWRIGHT: the playwright-core entry point (it lives in a cache outside the clone).
const { chromium } = await import(process.env.PLAYWRIGHT || "playwright-core");

const [url, out, waitS = "60", width = "1600", height = "1000"] = process.argv.slice(2);
if (!url || !out) {
  console.error("usage: node screenshot.mjs URL OUT.png [WAIT_S] [WIDTH] [HEIGHT]");
  process.exit(2);
}
const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
  args: [
    "--no-sandbox", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader", "--ignore-gpu-blocklist",
  ],
});
try {
  const page = await browser.newPage({ viewport: { width: Number(width), height: Number(height) } });
  page.on("console", (m) => { if (m.type() === "error") console.error("page:", m.text()); });
  await page.goto(url, { waitUntil: "load", timeout: Number(waitS) * 1000 });
  await page.waitForFunction(
    () => document.querySelector("canvas") && !document.body.innerText.includes("Loading"),
    null,
    { timeout: Number(waitS) * 1000, polling: 500 },
  );
  // The data arrives over gRPC after the viewer starts; give it time to lay out and draw.
  await page.waitForTimeout(Number(process.env.SETTLE_MS || 8000));
  await page.screenshot({ path: out });
  console.log(`screenshot: ${out}`);
} finally {
  await browser.close();
}
