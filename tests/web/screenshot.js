#!/usr/bin/env node
// Screenshot of a page in headless Debian chromium, driven by playwright-core.
//
//   node screenshot.js URL OUT.png [--wait SECONDS] [--size WIDTHxHEIGHT] [--again SECONDS]
//
// With --again, after each screenshot it prints "shot" and reads a line from stdin: "more"
// takes another one SECONDS later in the same page (the caller judges whether the viewer has
// drawn), anything else ends it, so a slow machine costs seconds, not another browser start.
//
// The Rerun web viewer is a wasm app drawn with WebGL: it needs a software GPU (SwiftShader)
// in a headless browser and about 20 s to load and draw; a bare `chromium --screenshot`
// fires before it has drawn anything, and a screenshot of it can take tens of seconds (90 s
// allowed). Only loopback URLs are expected here.
"use strict";

const { chromium } = require("playwright-core");

function parseArgs(argv) {
  const args = { wait: 20, width: 1600, height: 1000, again: null, positional: [] };
  for (let i = 0; i < argv.length; i++) {
    const a = argv[i];
    if (a === "--wait") args.wait = Number(argv[++i]);
    else if (a === "--again") args.again = Number(argv[++i]);
    else if (a === "--size") {
      const [w, h] = argv[++i].split("x").map(Number);
      args.width = w;
      args.height = h;
    } else args.positional.push(a);
  }
  const badAgain = args.again !== null && !(args.again > 0);
  if (args.positional.length !== 2 || !(args.wait >= 0) || !(args.width > 0) || !(args.height > 0) || badAgain) {
    console.error(
      "usage: node screenshot.js URL OUT.png [--wait SECONDS] [--size WIDTHxHEIGHT] [--again SECONDS]",
    );
    process.exit(2);
  }
  return args;
}

async function main() {
  const args = parseArgs(process.argv.slice(2));
  const [url, out] = args.positional;
  const browser = await chromium.launch({
    executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
    headless: true,
    args: [
      "--no-sandbox",
      "--use-angle=swiftshader",
      "--enable-unsafe-swiftshader",
      "--ignore-gpu-blocklist",
      "--disable-background-networking",
      "--disable-component-update",
      "--disable-sync",
      "--no-first-run",
    ],
  });
  try {
    const page = await browser.newPage({ viewport: { width: args.width, height: args.height } });
    page.on("console", (msg) => {
      if (msg.type() === "error") console.error(`page: ${msg.text()}`);
    });
    await page.goto(url, { waitUntil: "load", timeout: 60000 });
    await page.waitForTimeout(args.wait * 1000);
    await page.screenshot({ path: out, timeout: 90000 });
    if (args.again !== null) {
      const input = require("readline").createInterface({ input: process.stdin });
      const lines = input[Symbol.asyncIterator]();
      try {
        for (;;) {
          process.stdout.write("shot\n");
          const answer = await lines.next();
          if (answer.done || answer.value.trim() !== "more") break;
          await page.waitForTimeout(args.again * 1000);
          await page.screenshot({ path: out, timeout: 90000 });
        }
      } finally {
        input.close();
      }
    }
  } finally {
    await browser.close();
  }
}

main().catch((err) => {
  console.error(`screenshot failed: ${err.message}`);
  process.exit(1);
});
