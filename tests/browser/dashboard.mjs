#!/usr/bin/env node
// The kftune dashboard in a real browser: playwright-core driving Debian's headless Chromium.
//
//   node tests/browser/dashboard.mjs --base http://127.0.0.1:PORT --study ID --trial ID --screenshots DIR
//
// --base is the server root of a running `kftune serve`, --study a completed study on it,
// --trial the trial the new-study form uses. The script visits every view of the dashboard,
// checks the DOM contract (docs of the contract: the `data-*` attributes read below) against
// the API's own numbers, starts a study from the form and watches its progress arrive live,
// and saves one full-page screenshot per view into DIR. Any console error or uncaught page
// error fails the run. Exit status 0 when every check passed, 1 otherwise (each failure listed).
//
// Optional: --chromium PATH (default $CHROMIUM or /usr/bin/chromium), --headed, and
// --upload-valid DIR / --upload-invalid DIR: trial directories to submit through the trials
// view's upload form (the valid one must be stored, the invalid one refused with its problems);
// --token-base URL --token T: a service started with that token, where the page must ask for
// the token and then show the views (event streams included) with it.

import { mkdirSync, readFileSync } from 'node:fs';
import { join, resolve } from 'node:path';
import { parseArgs } from 'node:util';
import { chromium } from 'playwright-core';

// ---------------------------------------------------------------------------------------------
// Arguments and limits

const USAGE = 'usage: node dashboard.mjs --base URL --study ID --trial ID --screenshots DIR [--chromium PATH] [--headed]';
let args;
try {
  args = parseArgs({
    options: {
      base: { type: 'string' },
      study: { type: 'string' },
      trial: { type: 'string' },
      screenshots: { type: 'string' },
      'upload-valid': { type: 'string' },
      'upload-invalid': { type: 'string' },
      'no-joints-trial': { type: 'string' },
      'token-base': { type: 'string' },
      token: { type: 'string' },
      chromium: { type: 'string', default: process.env.CHROMIUM || '/usr/bin/chromium' },
      headed: { type: 'boolean', default: false },
      help: { type: 'boolean', short: 'h', default: false },
    },
    strict: true,
  }).values;
} catch (e) {
  console.error(`${e.message}\n${USAGE}`);
  process.exit(2);
}
if (args.help) {
  console.log(USAGE);
  process.exit(0);
}
for (const name of ['base', 'study', 'trial', 'screenshots']) {
  if (!args[name]) {
    console.error(`missing --${name}\n${USAGE}`);
    process.exit(2);
  }
}
const BASE = args.base.replace(/\/+$/, '');
const STUDY = String(Number(args.study));
const TRIAL = String(Number(args.trial));
const SHOTS = resolve(args.screenshots);
if (STUDY === 'NaN' || TRIAL === 'NaN') {
  console.error(`--study and --trial must be ids (numbers)\n${USAGE}`);
  process.exit(2);
}

const VIEW_TIMEOUT = 30_000; // a view loading its data and rendering
const PLOT_TIMEOUT = 20_000; // a canvas getting painted
const SETTLE_TIMEOUT = 8_000; // chart animations coming to rest before a screenshot
const ROW_TIMEOUT = 20_000; // the submitted study's row appearing
const LIVE_TIMEOUT = 60_000; // the submitted study completing
const TOTAL_TIMEOUT = 540_000; // the whole run, a backstop
const WIDE = 1400; // the desktop width every view is checked at
const NARROW = 800; // the narrow width every view must also work at

// The study watched live on its own page, then cancelled and deleted from it: many GA runs,
// so that some finish long before the last.
const WATCHED_STUDY = {
  filters: ['local', 'matricial'], calibrations: ['cal1', 'cal2', 'cal3', 'cal4'], population: 16, generations: 120, seed: 8,
  objective: 'window', name: 'watched from its page', notes: 'started by the browser test;\nto be cancelled',
};

// The study the form starts: long enough to be seen running.
const LIVE_STUDY = { filters: ['local'], calibrations: ['cal1', 'cal3'], population: 16, generations: 40, seed: 5 };

// ---------------------------------------------------------------------------------------------
// Reporting

const failures = [];
const notes = [];
const screenshots = [];
let current = 'start';

function ok(message) {
  console.log(`  ok    ${message}`);
}
function fail(message) {
  failures.push(`[${current}] ${message}`);
  console.log(`  FAIL  ${message}`);
}
function note(message) {
  notes.push(`[${current}] ${message}`);
  console.log(`  note  ${message}`);
}
function check(condition, message, detail = '') {
  if (condition) ok(message);
  else fail(detail ? `${message}: ${detail}` : message);
  return condition;
}
/** A Playwright error's first lines (its call log is long). */
function brief(error) {
  return String(error?.message ?? error).split('\n').filter((l) => l.trim()).slice(0, 4).join(' | ');
}
function show(value) {
  const text = JSON.stringify(value) ?? String(value);
  return text.length > 400 ? `${text.slice(0, 400)}…` : text;
}

const watchdog = setTimeout(() => {
  console.log(`\nFAILED: the run did not finish within ${TOTAL_TIMEOUT / 1000} s (at: ${current})`);
  for (const f of failures) console.log(`  - ${f}`);
  process.exit(1);
}, TOTAL_TIMEOUT);
watchdog.unref();

// ---------------------------------------------------------------------------------------------
// The API, read directly (the numbers the dashboard must show)

async function api(path) {
  const response = await fetch(`${BASE}${path}`);
  const text = await response.text();
  if (!response.ok) throw new Error(`GET ${path}: HTTP ${response.status} ${text.slice(0, 300)}`);
  return JSON.parse(text);
}

// ---------------------------------------------------------------------------------------------
// Helpers installed in every document before the dashboard's own scripts

function pageHelpers() {
  const visible = (el) => !!el && (typeof el.checkVisibility === 'function' ? el.checkVisibility() : el.offsetParent !== null);
  const kf = {
    visible,
    /** Visible elements matching `selector` (views may keep hidden siblings in the DOM). */
    all(selector, root = document) {
      return [...root.querySelectorAll(selector)].filter(visible);
    },
    one(selector, root = document) {
      return kf.all(selector, root)[0] ?? null;
    },
    /** The text of a visible error element, not counting one left over from the previous view. */
    errorText() {
      const stale = kf.stale;
      if (stale && (!stale.el.isConnected || !visible(stale.el) || stale.el.textContent !== stale.text)) kf.stale = null;
      const el = kf.all('[data-testid="error"]').find((e) => e !== kf.stale?.el);
      return el ? el.textContent.trim() || '(an empty error element)' : null;
    },
    /** Before navigating: an error shown now belongs to the view being left. */
    markStale() {
      const el = kf.one('[data-testid="error"]');
      kf.stale = el ? { el, text: el.textContent } : null;
    },
    /** Whether `view` finished loading, or the error it shows. */
    viewState(view) {
      const error = kf.errorText();
      if (error !== null) return { error };
      const b = document.body;
      if (b && b.dataset.view === view && b.dataset.ready === 'true') return { ready: true };
      return null;
    },
    canvasInfo(canvas) {
      const info = { width: canvas.width, height: canvas.height, painted: false };
      if (!canvas.width || !canvas.height) return info;
      const ctx = canvas.getContext('2d');
      if (!ctx) return { ...info, error: 'no 2d context' };
      const data = ctx.getImageData(0, 0, canvas.width, canvas.height).data;
      for (let i = 3; i < data.length; i += 4) {
        if (data[i] !== 0) {
          info.painted = true;
          break;
        }
      }
      return info;
    },
    /** The canvases of the plot `name`: found, sized and painted. */
    plot(name) {
      const host = kf.one(`[data-plot="${name}"]`);
      if (!host) return { found: false, canvases: [] };
      const canvases = host instanceof HTMLCanvasElement ? [host] : [...host.querySelectorAll('canvas')];
      return { found: true, canvases: canvases.map((c) => kf.canvasInfo(c)) };
    },
    plotReady(name) {
      const p = kf.plot(name);
      return p.found && p.canvases.length > 0 && p.canvases.every((c) => c.painted) ? p : null;
    },
    /** A cheap fingerprint of what every visible canvas shows. */
    signature() {
      return kf
        .all('canvas')
        .map((c) => {
          if (!c.width || !c.height) return `${c.width}x${c.height}`;
          return `${c.width}x${c.height}:${c.toDataURL()}`;
        })
        .join('|');
    },
    /** True once the canvases look the same on two polls in a row (animations over). */
    settled() {
      const s = kf.signature();
      const same = s === kf._lastSignature;
      kf._lastSignature = s;
      return same;
    },
  };
  window.__kf = kf;
}

// ---------------------------------------------------------------------------------------------
// Browser

mkdirSync(SHOTS, { recursive: true });
console.log(`kftune dashboard, in ${args.chromium}`);
console.log(`  base ${BASE}, study ${STUDY}, trial ${TRIAL}, screenshots ${SHOTS}`);

let browser;
let page;
let loads = 0;
const consoleErrors = [];
const pageErrors = [];

async function launch() {
  browser = await chromium.launch({
    executablePath: args.chromium,
    headless: !args.headed,
    args: ['--no-sandbox'],
    // Scrollbars stay: whether a wide table shows one is part of what is checked.
    ignoreDefaultArgs: ['--hide-scrollbars'],
    timeout: 60_000,
  });
  const context = await browser.newContext({ viewport: { width: WIDE, height: 900 }, deviceScaleFactor: 1, acceptDownloads: true });
  await context.addInitScript(pageHelpers);
  page = await context.newPage();
  page.setDefaultTimeout(VIEW_TIMEOUT);
  page.on('console', (message) => {
    if (message.type() !== 'error') return;
    // The browser logs every non-2xx fetch; one the check itself provokes is no error.
    if (expectedHttpErrors > 0 && /status of 422\b/.test(message.text())) {
      expectedHttpErrors--;
      console.log(`  (expected) ${message.text()}`);
      return;
    }
    if (expectedHttpErrors401 > 0 && /status of 401\b/.test(message.text())) {
      console.log(`  (expected) ${message.text()}`);
      return;
    }
    const where = message.location();
    let at = where?.url ? ` (${where.url}:${where.lineNumber})` : '';
    if (/\/favicon\.ico\b/.test(where?.url ?? '')) at += ' — declare an icon, e.g. <link rel="icon" href="data:,">';
    consoleErrors.push(`[${current}] console error: ${message.text()}${at}`);
    console.log(`  !     console error: ${message.text()}${at}`);
  });
  page.on('pageerror', (error) => {
    pageErrors.push(`[${current}] page error: ${brief(error)}`);
    console.log(`  !     page error: ${brief(error)}`);
  });
  page.on('load', () => loads++);
  // Delete buttons ask first; the test says yes.
  page.on('dialog', (dialog) => dialog.accept().catch(() => {}));
  console.log(`  browser ${browser.version()}`);
}

let opened = false;
let expectedHttpErrors = 0;
let expectedHttpErrors401 = 0;

/** Go to `route` (`/#/…`) and wait until the view named `view` is ready. */
async function open(route, view) {
  const hash = route.slice(route.indexOf('#'));
  if (!opened) {
    const response = await page.goto(`${BASE}/${hash}`, { waitUntil: 'domcontentloaded', timeout: VIEW_TIMEOUT });
    if (!response?.ok()) {
      throw new Fatal(`GET ${BASE}/ answered HTTP ${response?.status()}: the dashboard is not served there`);
    }
    opened = true;
  } else {
    await page.evaluate((h) => {
      window.__kf.markStale();
      location.hash = h;
    }, hash);
  }
  let state;
  try {
    state = await (
      await page.waitForFunction((v) => window.__kf?.viewState(v), view, { timeout: VIEW_TIMEOUT, polling: 50 })
    ).jsonValue();
  } catch (e) {
    const body = await page
      .evaluate(() => ({ view: document.body?.dataset.view, ready: document.body?.dataset.ready, hash: location.hash }))
      .catch(() => ({}));
    throw new Error(
      `${hash}: view "${view}" not ready within ${VIEW_TIMEOUT / 1000} s ` +
        `(body data-view=${show(body.view)} data-ready=${show(body.ready)}, location ${body.hash}): ${brief(e)}`,
    );
  }
  if (state.error) throw new Error(`${hash}: the view shows an error: ${state.error}`);
  ok(`${hash} ready (data-view="${view}")`);
}

/** Wait for the plot `name` to have painted, non-empty canvases. */
async function expectPlot(name) {
  try {
    const p = await (
      await page.waitForFunction((n) => window.__kf.plotReady(n), name, { timeout: PLOT_TIMEOUT, polling: 100 })
    ).jsonValue();
    ok(`plot "${name}": ${p.canvases.map((c) => `${c.width}×${c.height}`).join(', ')} canvas(es), painted`);
    return true;
  } catch (e) {
    const p = await page.evaluate((n) => window.__kf.plot(n), name).catch(() => null);
    if (!p?.found) fail(`plot "${name}": no visible [data-plot="${name}"] element`);
    else if (!p.canvases.length) fail(`plot "${name}": no <canvas> inside [data-plot="${name}"]`);
    else fail(`plot "${name}": canvas(es) empty after ${PLOT_TIMEOUT / 1000} s: ${show(p.canvases)}`);
    return false;
  }
}

/**
 * Let chart animations finish, then save a screenshot as NAME.png: the full page, or with
 * `{ fullPage: false }` the viewport only (for long tables, whose full pages run to megabytes).
 */
async function screenshot(name, { fullPage = true } = {}) {
  try {
    await page.evaluate(() => {
      window.__kf._lastSignature = undefined;
    });
    await page.waitForFunction(() => window.__kf.settled(), null, { timeout: SETTLE_TIMEOUT, polling: 250 });
  } catch {
    note(`charts still changing after ${SETTLE_TIMEOUT / 1000} s; screenshot taken anyway`);
  }
  const path = join(SHOTS, `${name}.png`);
  try {
    await page.screenshot({ path, fullPage });
    screenshots.push(path);
    ok(`screenshot ${path}`);
  } catch (e) {
    fail(`screenshot ${name}.png: ${brief(e)}`);
  }
}

/** A failure after which checking the other views makes no sense. */
class Fatal extends Error {}

async function view(name, fn, shot = name) {
  current = name;
  console.log(`\n== ${name}`);
  try {
    await fn();
  } catch (e) {
    if (e instanceof Fatal) throw e;
    fail(brief(e));
    // Still show what the page looked like.
    if (page && !screenshots.some((p) => p.endsWith(`/${shot}.png`))) await screenshot(shot).catch(() => {});
  }
}

// ---------------------------------------------------------------------------------------------
// The views

async function trialsView() {
  const trials = await api('/api/trials');
  await open('/#/trials', 'trials');
  const ids = await page.evaluate(() => {
    const table = window.__kf.one('table[data-testid="trials"]');
    return table ? [...table.querySelectorAll('tr[data-trial-id]')].map((tr) => tr.dataset.trialId) : null;
  });
  const deletable = await page.evaluate(() =>
    [...document.querySelectorAll('tr[data-trial-id]')].every((tr) => tr.querySelector('button[data-testid="delete-trial"]')),
  );
  check(deletable, 'every trial row has a button[data-testid="delete-trial"]');
  if (check(ids !== null, 'table[data-testid="trials"]')) {
    const expected = trials.map((t) => String(t.id));
    check(ids.includes(TRIAL), `a row tr[data-trial-id="${TRIAL}"]`, `rows: ${show(ids)}`);
    check(
      sameSet(ids, expected),
      `one row per trial (${expected.length})`,
      `rows ${show(ids)}, API trials ${show(expected)}`,
    );
  }
  await screenshot('trials');
}

async function studiesView() {
  const studies = await api('/api/studies');
  await open('/#/studies', 'studies');
  const rows = await page.evaluate(() => {
    const table = window.__kf.one('table[data-testid="studies"]');
    if (!table) return null;
    return [...table.querySelectorAll('tr[data-study-id]')].map((tr) => {
      const progress = tr.querySelector('progress');
      return {
        id: tr.dataset.studyId,
        state: tr.querySelector('[data-testid="state"]')?.textContent.trim() ?? null,
        progress: progress ? { value: progress.value, max: progress.max } : null,
      };
    });
  });
  if (check(rows !== null, 'table[data-testid="studies"]')) {
    check(
      sameSet(
        rows.map((r) => r.id),
        studies.map((s) => String(s.id)),
      ),
      `one row per study (${studies.length})`,
      `rows ${show(rows.map((r) => r.id))}, API ${show(studies.map((s) => s.id))}`,
    );
    const states = ['queued', 'running', 'completed', 'failed', 'cancelled'];
    const bad = rows.filter((r) => !states.includes(r.state));
    check(!bad.length, 'every row has a [data-testid="state"] of queued|running|completed|failed|cancelled', show(bad));
    const noProgress = rows.filter((r) => !r.progress);
    check(!noProgress.length, 'every row has a <progress>', `rows without: ${show(noProgress.map((r) => r.id))}`);
    for (const s of studies.filter((s) => ['completed', 'failed', 'cancelled'].includes(s.state))) {
      const row = rows.find((r) => r.id === String(s.id));
      if (row) check(row.state === s.state, `study ${s.id} shows state "${s.state}"`, `shows ${show(row.state)}`);
    }
    const mine = rows.find((r) => r.id === STUDY);
    if (check(!!mine, `a row tr[data-study-id="${STUDY}"]`) && mine.progress) {
      const { value, max } = mine.progress;
      check(max > 0 && value === max, `completed study ${STUDY}'s progress is full`, `${value}/${max}`);
    }
  }
  const form = await page.evaluate(() => !!window.__kf.one('form[data-testid="new-study"]'));
  check(form, 'form[data-testid="new-study"]');
  await screenshot('studies');
}

async function table1View() {
  const results = await api(`/api/studies/${STUDY}/results`);
  const table1 = results.table1;
  await open(`/#/studies/${STUDY}/table1`, 'table1');
  const page1 = await page.evaluate(() => {
    const table = window.__kf.one('table[data-testid="table1"]');
    if (!table) return null;
    const cells = [...table.querySelectorAll('td[data-value]')].map((td) => ({
      row: td.dataset.row ?? null,
      method: td.dataset.method ?? null,
      column: td.dataset.column ?? null,
      value: td.dataset.value,
      text: td.textContent.trim(),
      title: td.getAttribute('title'),
    }));
    const csv = window.__kf.one('a[data-testid="csv"]');
    return { cells, csv: csv ? csv.getAttribute('href') : null };
  });
  if (!check(page1 !== null, 'table[data-testid="table1"]')) {
    await screenshot('table1');
    return;
  }
  compareTable1(table1, page1.cells);

  if (check(page1.csv !== null, 'a[data-testid="csv"]')) {
    const href = new URL(page1.csv, `${BASE}/`);
    const wanted = `/api/studies/${STUDY}/results`;
    const format = href.searchParams.get('format');
    if (check(href.pathname === wanted && format === 'csv', `CSV link points to ${wanted}?format=csv`, page1.csv)) {
      const response = await fetch(href);
      const body = await response.text();
      check(
        response.ok && body.trim().split('\n').length > 1,
        'the CSV link downloads rows',
        `HTTP ${response.status}, ${body.length} bytes`,
      );
    }
  }
  await screenshot('table1');
}

/**
 * Table 1 of the API is {columns: [{method, calibration, group}], rows: [{label, cells: [{mean, sd}]}]}
 * (rows: the segments, `mean`, `accel use`; columns: every method × calibration, `cells[i]` under
 * `columns[i]`). A cell of the page is td[data-row=LABEL][data-column="METHOD/CALIBRATION"][data-value=MEAN]
 * (or, equivalently, td[data-row=LABEL][data-method=METHOD][data-column=CALIBRATION][data-value=MEAN]);
 * a cell the API has no number for (null: NaN in the study) has no data-value.
 */
function cellKey(c) {
  if (c.row === null || c.column === null) return null;
  if (c.method !== null) return { row: c.row, method: c.method, calibration: c.column };
  const slash = c.column.indexOf('/');
  if (slash < 0) return null;
  return { row: c.row, method: c.column.slice(0, slash), calibration: c.column.slice(slash + 1) };
}

function compareTable1(table1, cells) {
  if (!table1 || !Array.isArray(table1.columns) || !Array.isArray(table1.rows)) {
    fail(`the API's table1 does not have the expected {columns, rows} shape: ${show(table1)}`);
    return;
  }
  const key = (row, method, column) => JSON.stringify([row, method, column]);
  const expected = new Map();
  for (const row of table1.rows) {
    row.cells.forEach((cell, i) => {
      const col = table1.columns[i];
      if (typeof cell.mean === 'number') {
        expected.set(key(row.label, col.method, col.calibration), { mean: cell.mean, sd: cell.sd, row: row.label });
      }
    });
  }
  const seen = new Map();
  const problems = [];
  const unkeyed = cells.filter((c) => cellKey(c) === null);
  if (unkeyed.length) {
    problems.push(
      `${unkeyed.length} td[data-value] without data-row and data-column="METHOD/CALIBRATION" ` +
        `(or data-method and data-column="CALIBRATION"), e.g. ${show(unkeyed[0])}`,
    );
  }
  for (const c of cells) {
    const ck = cellKey(c);
    if (ck === null) continue;
    const k = key(ck.row, ck.method, ck.calibration);
    const where = `row ${show(ck.row)}, column ${show(`${ck.method}/${ck.calibration}`)}`;
    if (seen.has(k)) {
      problems.push(`two cells for ${where}`);
      continue;
    }
    seen.set(k, c);
    const want = expected.get(k);
    if (!want) {
      problems.push(`a cell the API has no number for: ${where} (data-value ${show(c.value)})`);
      continue;
    }
    const value = Number(c.value);
    if (c.value.trim() === '' || value !== want.mean) {
      problems.push(`${where}: data-value ${show(c.value)} is not the API's ${want.mean}`);
    }
    if (c.text !== want.mean.toFixed(2)) {
      problems.push(`${where}: text ${show(c.text)}, expected ${show(want.mean.toFixed(2))}`);
    }
    if (c.title !== null && !c.title.startsWith('SD ')) {
      problems.push(`${where}: title ${show(c.title)} does not start with "SD "`);
    }
    // Every RMSE cell has an SD (the `accel use` row's SD is a placeholder 0).
    if (want.row !== 'accel use' && typeof want.sd === 'number' && c.title === null) {
      problems.push(`${where}: no title "SD …" (the API's SD is ${want.sd})`);
    }
  }
  const absent = [...expected.keys()].filter((k) => !seen.has(k));
  if (absent.length) {
    problems.push(
      `${absent.length} API number(s) without a cell, e.g. ${absent
        .slice(0, 3)
        .map((k) => JSON.parse(k).join('/'))
        .join(', ')}`,
    );
  }
  const shown = problems.slice(0, 12);
  if (problems.length > shown.length) shown.push(`… and ${problems.length - shown.length} more`);
  check(
    !problems.length && cells.length === expected.size,
    `Table 1: ${cells.length} cells, the API's ${expected.size} numbers (${table1.rows.length} rows × ${table1.columns.length} columns), every data-value and text exact`,
    shown.join('; '),
  );
}

async function studyParametersView() {
  await open(`/#/studies/${STUDY}/parameters`, 'study-parameters');
  await page.locator('[data-testid="raw-parameters"] summary').first().click();
  const rows = await page.evaluate(() => {
    const table = window.__kf.one('table[data-testid="parameters"]');
    return table ? table.querySelectorAll('tbody tr').length : null;
  });
  if (check(rows !== null, 'table[data-testid="parameters"]')) check(rows > 0, `parameter rows (${rows})`);
  await screenshot('study-parameters', { fullPage: false });
}

async function tracesView() {
  await open(`/#/studies/${STUDY}/traces`, 'traces');
  const selects = await page.evaluate(() =>
    Object.fromEntries(
      ['calibration', 'segment', 'opt_start', 'val_start'].map((name) => {
        const s = window.__kf.one(`select[name="${name}"]`);
        return [name, s ? { value: s.value, options: [...s.options].map((o) => o.value) } : null];
      }),
    ),
  );
  for (const [name, s] of Object.entries(selects)) {
    check(s !== null && s.options.length > 0, `select[name="${name}"] with options`, s ? 'no options' : 'missing');
  }
  const boxes = await page.evaluate(() => window.__kf.all('[data-testid="trace-choice"] input[name="filters"]').length);
  check(boxes > 0, `a checkbox per filter to overlay (${boxes})`);
  await expectPlot('traces');
  await screenshot('traces');

  const segment = selects.segment;
  const other = segment?.options.find((v) => v !== segment.value && v !== '');
  if (!other) {
    fail(`select[name="segment"] has no other segment to switch to: ${show(segment)}`);
    return;
  }
  // Mark what is drawn now, change the segment, and wait for a redraw that is not empty.
  await page.evaluate(() => {
    const kf = window.__kf;
    kf.before = kf.signature();
    for (const c of document.querySelectorAll('[data-plot="traces"] canvas')) c.__kfOld = true;
  });
  await page.locator('select[name="segment"]:visible').first().selectOption(other);
  try {
    await page.waitForFunction(
      () => {
        const kf = window.__kf;
        if (document.body.dataset.ready !== 'true') return false;
        const canvases = kf.all('[data-plot="traces"] canvas');
        const redrawn = canvases.some((c) => !c.__kfOld) || kf.signature() !== kf.before;
        return redrawn && kf.plotReady('traces');
      },
      null,
      { timeout: PLOT_TIMEOUT, polling: 100 },
    );
    ok(`segment ${show(segment.value)} → ${show(other)}: the traces plot re-rendered, not empty`);
  } catch (e) {
    const p = await page.evaluate(() => window.__kf.plot('traces')).catch(() => null);
    fail(`segment ${show(segment.value)} → ${show(other)}: no non-empty re-render within ${PLOT_TIMEOUT / 1000} s (${show(p)})`);
  }
  const error = await page.evaluate(() => window.__kf.errorText());
  check(error === null, 'no error after changing the segment', error);
}

async function intervalsView() {
  await open(`/#/studies/${STUDY}/intervals`, 'intervals');
  for (const name of ['rmse-segment', 'rmse-filter', 'rmse-calibration', 'rmse-filter-calibration']) await expectPlot(name);
  await screenshot('intervals');
}

async function convergenceView() {
  await open(`/#/studies/${STUDY}/convergence`, 'convergence');
  await expectPlot('convergence');
  await screenshot('convergence');
}

async function anovaView() {
  await open(`/#/studies/${STUDY}/anova`, 'anova');
  const found = await page.evaluate(() => {
    const table = window.__kf.one('table[data-testid="anova"]');
    const caveat = window.__kf.one('[data-testid="caveat"]');
    return {
      rows: table ? (table.querySelectorAll('tbody tr').length || table.querySelectorAll('tr').length - 1) : null,
      caveat: caveat ? caveat.textContent.trim() : null,
    };
  });
  if (check(found.rows !== null, 'table[data-testid="anova"]')) check(found.rows > 0, `ANOVA rows (${found.rows})`);
  if (check(found.caveat !== null, '[data-testid="caveat"]')) {
    check(/not independent/i.test(found.caveat), 'the caveat says the measurements are "not independent"', show(found.caveat));
  }
  await screenshot('anova');
}

async function parametersView() {
  await open('/#/parameters', 'parameters');
  const rowFilters = () =>
    page.evaluate(() => {
      const table = window.__kf.one('table[data-testid="parameters"]');
      return table ? [...table.querySelectorAll('tbody tr')].map((tr) => tr.dataset.filter ?? null) : null;
    });
  const before = await rowFilters();
  if (!check(before !== null, 'table[data-testid="parameters"]')) return;
  check(before.length > 0, `parameter rows (${before.length})`);
  check(!before.includes(null), 'every row has data-filter', `${before.filter((f) => f === null).length} without`);
  const counts = tally(before);
  const options = await page.evaluate(() => {
    const s = window.__kf.one('[data-testid="parameter-filter"] select[name="filter"]');
    return s ? [...s.options].map((o) => o.value) : null;
  });
  if (!check(options !== null, '[data-testid="parameter-filter"] select[name="filter"]')) return;
  if (!check(options.includes('local'), 'an option "local"', show(options))) return;
  if (!Object.keys(counts).some((f) => f !== 'local')) note(`only local rows before filtering (${show(counts)}): the filter check proves little`);

  await page.locator('[data-testid="parameter-filter"] select[name="filter"]:visible').first().selectOption('local');
  const onlyLocal = () =>
    page.waitForFunction(
      () => {
        if (document.body.dataset.ready === 'false') return false;
        const table = window.__kf.one('table[data-testid="parameters"]');
        const rows = table ? [...table.querySelectorAll('tbody tr')] : [];
        return rows.length > 0 && rows.every((tr) => tr.dataset.filter === 'local') ? rows.length : false;
      },
      null,
      { timeout: VIEW_TIMEOUT, polling: 100 },
    );
  try {
    const n = await (await onlyLocal()).jsonValue();
    ok(`choosing "local" leaves only local rows (${n}; before: ${show(counts)})`);
    await screenshot('parameters', { fullPage: false });
  } catch {
    const after = await rowFilters();
    // Would submitting have applied it? Only to make the message precise.
    await page
      .evaluate(() => window.__kf.one('form[data-testid="parameter-filter"], [data-testid="parameter-filter"] form')?.requestSubmit())
      .catch(() => {});
    const submitted = await onlyLocal()
      .then(() => true)
      .catch(() => false);
    fail(
      `choosing "local" did not leave only local rows within ${VIEW_TIMEOUT / 1000} s: rows ${show(tally(after ?? []))}` +
        (submitted ? ' (submitting the form did apply it: the filter must apply on change)' : ''),
    );
  }
}

async function liveStudy() {
  const known = (await api('/api/studies')).map((s) => String(s.id));
  await open('/#/studies', 'studies');
  const form = page.locator('form[data-testid="new-study"]:visible').first();
  if (!(await form.count())) throw new Error('no form[data-testid="new-study"]');

  // Fill the form: one filter, two calibrations, a study long enough to be seen running.
  const trialSelect = form.locator('select[name="trial"]');
  const trialOptions = await trialSelect.evaluate((s) => [...s.options].map((o) => o.value)).catch(() => null);
  if (!check(trialOptions !== null, 'select[name="trial"]')) return;
  if (!check(trialOptions.includes(TRIAL), `select[name="trial"] offers trial ${TRIAL}`, show(trialOptions))) return;
  // A trial without joint sensors greys out the Markovian filter, with the reason (SPEC §3).
  const markovian = form.locator('input[type="checkbox"][name="filters"][value="markovian"]');
  if (args['no-joints-trial']) {
    await trialSelect.selectOption(args['no-joints-trial']);
    const greyed = await markovian.evaluate((e) => ({ disabled: e.disabled, checked: e.checked }));
    check(greyed.disabled && !greyed.checked, 'a trial without joints: Markovian disabled and unchecked', show(greyed));
    const reason = await form.locator('[data-testid="filter-reason"]').textContent();
    check(/joint sensors/.test(reason || ''), 'a trial without joints: the reason is shown', show(reason));
  }
  await trialSelect.selectOption(TRIAL);
  check(!(await markovian.isDisabled()), 'a trial with joints: Markovian enabled');
  for (const [name, wanted] of [
    ['filters', LIVE_STUDY.filters],
    ['calibrations', LIVE_STUDY.calibrations],
  ]) {
    const boxes = form.locator(`input[type="checkbox"][name="${name}"]`);
    const values = await boxes.evaluateAll((els) => els.map((e) => e.value));
    if (!check(wanted.every((w) => values.includes(w)), `checkboxes ${name} include ${wanted.join(', ')}`, show(values))) return;
    for (let i = 0; i < values.length; i++) await boxes.nth(i).setChecked(wanted.includes(values[i]));
  }
  for (const name of ['population', 'generations', 'seed']) {
    const input = form.locator(`input[name="${name}"]`);
    if (!check((await input.count()) > 0, `input[name="${name}"]`)) return;
    await input.first().fill(String(LIVE_STUDY[name]));
  }
  const submit = form.locator('button[type="submit"], input[type="submit"], button:not([type])').first();
  if (!check((await submit.count()) > 0, 'a submit button')) return;

  // Watch every new study row from before the submission: a MutationObserver (and a 25 ms
  // poll, in case a mutation is missed) logs each distinct state and progress value.
  const loadsBefore = loads;
  await page.evaluate((ids) => {
    const known = new Set(ids);
    const live = { token: Math.random(), t0: performance.now(), log: [], last: {} };
    const record = () => {
      for (const tr of document.querySelectorAll('tr[data-study-id]')) {
        const id = tr.dataset.studyId;
        if (known.has(id)) continue;
        const progress = tr.querySelector('progress');
        const entry = {
          id,
          state: tr.querySelector('[data-testid="state"]')?.textContent.trim() ?? null,
          value: progress ? progress.value : null,
          max: progress ? progress.max : null,
        };
        const k = `${entry.state}|${entry.value}|${entry.max}`;
        if (live.last[id] === k) continue;
        live.last[id] = k;
        live.log.push({ ...entry, t: Math.round(performance.now() - live.t0) });
      }
    };
    live.observer = new MutationObserver(record);
    live.observer.observe(document.documentElement, { subtree: true, childList: true, attributes: true, characterData: true });
    live.timer = setInterval(record, 25);
    window.__kfLive = live;
  }, known);
  await submit.click();

  // The new row.
  let id;
  try {
    const found = await (
      await page.waitForFunction(
        () => {
          const error = window.__kf.errorText();
          if (error !== null) return { error };
          const row = window.__kfLive?.log[0];
          return row ? { id: row.id } : null;
        },
        null,
        { timeout: ROW_TIMEOUT, polling: 50 },
      )
    ).jsonValue();
    if (found.error) throw new Error(`the page shows an error after submitting: ${found.error}`);
    id = found.id;
    ok(`the new study's row appeared: tr[data-study-id="${id}"]`);
  } catch (e) {
    const live = await page.evaluate(() => !!window.__kfLive).catch(() => false);
    throw new Error(
      live
        ? `no new study row within ${ROW_TIMEOUT / 1000} s of submitting: ${brief(e)}`
        : 'the page reloaded on submit (the form must not navigate)',
    );
  }

  // The running screenshot: once it runs (or if it is already done, say so).
  const rowState = (states) =>
    page.waitForFunction(
      ([sid, wanted]) => {
        const tr = document.querySelector(`tr[data-study-id="${sid}"]`);
        const state = tr?.querySelector('[data-testid="state"]')?.textContent.trim();
        return wanted.includes(state) ? state : null;
      },
      [id, states],
      { timeout: LIVE_TIMEOUT, polling: 20 },
    );
  /** What the page showed of the new row, and what the API says, for failure messages. */
  const seen = async () => {
    const log = (await page.evaluate(() => window.__kfLive?.log ?? null).catch(() => null)) ?? [];
    const mine = log.filter((e) => e.id === id).map((e) => `${e.t}ms ${e.state} ${e.value}/${e.max}`);
    const shown = mine.length > 8 ? [...mine.slice(0, 4), '…', ...mine.slice(-3)] : mine;
    const apiState = await api(`/api/studies/${id}`).then((r) => r.state, (e) => brief(e));
    return `the page showed: ${shown.join(', ') || 'nothing'}; the API says ${apiState}`;
  };
  const terminal = ['completed', 'failed', 'cancelled'];
  let state;
  try {
    state = await (await rowState(['running', ...terminal])).jsonValue();
  } catch (e) {
    throw new Error(`study ${id} never shown running or finished within ${LIVE_TIMEOUT / 1000} s (${await seen()})`);
  }
  if (state === 'running') {
    current = 'studies-running';
    await page.screenshot({ path: join(SHOTS, 'studies-running.png'), fullPage: true });
    screenshots.push(join(SHOTS, 'studies-running.png'));
    const after = await page.evaluate((sid) => document.querySelector(`tr[data-study-id="${sid}"] [data-testid="state"]`)?.textContent.trim(), id);
    ok(`screenshot ${join(SHOTS, 'studies-running.png')} (state running${after !== 'running' ? `, ${after} once taken` : ''})`);
    current = 'live-study';
  } else {
    current = 'studies-running';
    note(`study ${id} was already ${state} when first seen running; studies-running.png shows it ${state}`);
    await page.screenshot({ path: join(SHOTS, 'studies-running.png'), fullPage: true });
    screenshots.push(join(SHOTS, 'studies-running.png'));
    current = 'live-study';
  }

  // Until completed, with full progress.
  try {
    state = await (await rowState(terminal)).jsonValue();
  } catch (e) {
    throw new Error(`study ${id} not shown completed within ${LIVE_TIMEOUT / 1000} s (${await seen()})`);
  }
  if (!check(state === 'completed', `study ${id} reached "completed" on the page`, `it is ${state}`)) return;
  try {
    await page.waitForFunction(
      (sid) => {
        const p = document.querySelector(`tr[data-study-id="${sid}"] progress`);
        return p && p.max > 0 && p.value === p.max;
      },
      id,
      { timeout: 10_000, polling: 50 },
    );
    ok(`study ${id}'s progress is full`);
  } catch {
    fail(`study ${id} is shown completed but its <progress> is not full (${await seen()})`);
  }

  const live = await page.evaluate(() => {
    const l = window.__kfLive;
    if (!l) return null;
    l.observer.disconnect();
    clearInterval(l.timer);
    return { log: l.log };
  });
  if (!check(live !== null && loads === loadsBefore, 'no page reload since submitting', `page loads: ${loads - loadsBefore}`)) return;

  const log = live.log.filter((e) => e.id === id);
  const others = [...new Set(live.log.filter((e) => e.id !== id).map((e) => e.id))];
  if (others.length) note(`other new rows appeared meanwhile: ${show(others)}`);
  const values = log.map((e) => (e.value === null ? 'none' : `${e.value}/${e.max}`));
  const distinct = [...new Set(values)];
  const intermediate = log.filter((e) => e.max > 0 && e.value > 0 && e.value < e.max);
  const last = log[log.length - 1];
  const finalReached = last?.state === 'completed' && last.max > 0 && last.value === last.max;
  const shownLog = log.length > 12 ? [...log.slice(0, 6), '…', ...log.slice(-5)] : log;
  console.log(
    `  progress observed (${log.length} distinct states, ${intermediate.length} intermediate): ` +
      shownLog.map((e) => (e === '…' ? '…' : `${e.t}ms ${e.state} ${e.value}/${e.max}`)).join(', '),
  );
  check(
    distinct.length >= 2 && finalReached,
    `progress updated live without a reload (${distinct.length} distinct values, ${intermediate.length} intermediate, final ${last ? `${last.value}/${last.max}` : 'none'})`,
    log.length <= 1
      ? `the row was only ever seen as ${show(log[0])}: no live update observed`
      : `the progress element never changed: ${show(distinct)}`,
  );
  const decreasing = log.some((e, i) => i > 0 && e.max === log[i - 1].max && e.value < log[i - 1].value);
  if (decreasing) note('the progress value went backwards at some point');

  // The study the form started is the one asked for.
  const record = await api(`/api/studies/${id}`);
  const config = record.config ?? {};
  const got = {
    trials: record.trial_ids?.map(String),
    filters: config.filters,
    calibrations: config.calibrations,
    population: config.ga?.population,
    generations: config.ga?.generations,
    seed: config.seed,
  };
  const wanted = { trials: [TRIAL], ...LIVE_STUDY };
  check(
    JSON.stringify(got) === JSON.stringify(wanted),
    'the API has the study the form described',
    `API ${show(got)}, form ${show(wanted)}`,
  );
  check(record.state === 'completed', `the API says study ${id} is completed`, record.state);
  const total = record.progress ?? {};
  console.log(`  API progress of study ${id}: ${show(total)}`);
}

// ---------------------------------------------------------------------------------------------
// The answer first, wide tables, downloads, the parameter summary, overlaid traces, the ANOVA's
// numbers, a study watched live, cancelled and deleted from its page, and the narrow layout

/** A download the click on `locator` starts: its suggested name and bytes. */
async function downloadOf(locator, what) {
  const [download] = await Promise.all([page.waitForEvent('download', { timeout: 15_000 }), locator.click()]);
  const path = await download.path();
  const failure = await download.failure();
  if (failure) throw new Error(`${what}: the download failed: ${failure}`);
  return { name: download.suggestedFilename(), bytes: readFileSync(path) };
}

/** Parse RFC 4180 CSV (quotes, doubled quotes, CRLF) into rows of cells. */
function parseCsv(text) {
  const rows = [];
  let row = [];
  let cell = '';
  let quoted = false;
  for (let i = 0; i < text.length; i++) {
    const c = text[i];
    if (quoted) {
      if (c === '"' && text[i + 1] === '"') { cell += '"'; i++; } else if (c === '"') quoted = false; else cell += c;
    } else if (c === '"') quoted = true;
    else if (c === ',') { row.push(cell); cell = ''; } else if (c === '\n' || c === '\r') {
      if (c === '\r' && text[i + 1] === '\n') i++;
      row.push(cell); rows.push(row); row = []; cell = '';
    } else cell += c;
  }
  if (cell !== '' || row.length) { row.push(cell); rows.push(row); }
  return rows;
}

/** Every visible table's CSV button downloads that table: as many rows and columns as shown. */
async function checkTableCsv(testid) {
  const button = page.locator(`[data-testid="table-csv"][data-table="${testid}"]:visible`).first();
  if (!check((await button.count()) === 1, `table "${testid}" has a CSV button`)) return;
  const shown = await page.evaluate((t) => {
    const table = window.__kf.one(`table[data-testid="${t}"]`);
    return { rows: table.rows.length, columns: Math.max(...[...table.rows].map((r) => [...r.cells].reduce((n, c) => n + (c.colSpan || 1), 0))) };
  }, testid);
  const { name, bytes } = await downloadOf(button, `${testid} CSV`);
  const rows = parseCsv(bytes.toString('utf8'));
  check(
    name.endsWith('.csv') && rows.length === shown.rows && rows.every((r) => r.length === shown.columns),
    `table "${testid}" downloads as ${name}: ${rows.length} rows × ${rows[0]?.length} columns, as shown`,
    `shown ${shown.rows} × ${shown.columns}, CSV row lengths ${show([...new Set(rows.map((r) => r.length))])}`,
  );
  return rows;
}

/** A plot's PNG and SVG downloads: a PNG file, and an SVG with a vector element per dataset. */
async function checkPlotDownloads(name) {
  const png = await downloadOf(page.locator(`[data-testid="plot-png"][data-plot-name="${name}"]:visible`).first(), `${name} PNG`);
  const signature = png.bytes.subarray(0, 8).toString('hex');
  check(signature === '89504e470d0a1a0a' && png.bytes.length > 2000, `plot "${name}" downloads as PNG (${png.name}, ${png.bytes.length} bytes)`, signature);
  const svg = await downloadOf(page.locator(`[data-testid="plot-svg"][data-plot-name="${name}"]:visible`).first(), `${name} SVG`);
  const text = svg.bytes.toString('utf8');
  const series = JSON.parse((await page.evaluate((n) => window.__kf.one(`[data-plot="${n}"]`)?.dataset.series, name)) || '[]');
  const groups = (text.match(/<g class="dataset"/g) || []).length;
  const shapes = (text.match(/<(polyline|rect|circle|line) /g) || []).length;
  check(
    text.startsWith('<svg') && text.trim().endsWith('</svg>') && groups === series.length && shapes > groups && !/data:image/.test(text),
    `plot "${name}" downloads as vector SVG (${svg.name}: ${groups} datasets, ${shapes} shapes, no embedded raster)`,
    `${groups} dataset groups for ${series.length} series, ${shapes} shapes, starts ${show(text.slice(0, 60))}`,
  );
}

/**
 * Table `testid` at the current width: every column reachable by scrolling its box, a
 * scrollbar that takes space (not a hidden overlay) when it overflows, and its first column
 * fixed while scrolled.
 */
async function checkWideTable(testid) {
  const r = await page.evaluate((t) => {
    const table = window.__kf.one(`table[data-testid="${t}"]`);
    if (!table) return null;
    const wrap = table.closest('.table-wrap');
    wrap.scrollIntoView({ block: 'center' });
    const out = { scrollWidth: wrap.scrollWidth, clientWidth: wrap.clientWidth, bar: wrap.offsetHeight - wrap.clientHeight, page: document.documentElement.scrollWidth - document.documentElement.clientWidth };
    out.overflows = wrap.scrollWidth > wrap.clientWidth + 1;
    wrap.scrollLeft = wrap.scrollWidth;
    const box = wrap.getBoundingClientRect();
    const head = table.tHead.rows[table.tHead.rows.length - 1];
    const unreachable = [...head.cells].filter((c) => {
      c.scrollIntoView({ block: 'nearest', inline: 'nearest' });
      const cr = c.getBoundingClientRect();
      return cr.right > box.right + 1 || cr.left < box.left - 1;
    }).map((c) => c.textContent.trim());
    wrap.scrollLeft = wrap.scrollWidth;
    const first = table.tBodies[0].rows[0].cells[0];
    const fr = first.getBoundingClientRect();
    const hit = document.elementFromPoint(fr.left + 4, fr.top + fr.height / 2);
    out.unreachable = unreachable;
    out.stickyLeft = Math.round(fr.left - box.left);
    out.stickyOnTop = !!hit && (hit === first || first.contains(hit));
    out.position = getComputedStyle(first).position;
    wrap.scrollLeft = 0;
    return out;
  }, testid);
  if (!check(r !== null, `table[data-testid="${testid}"]`)) return;
  const width = page.viewportSize().width;
  check(!r.unreachable.length, `${testid} at ${width} px: every column reachable (${r.scrollWidth} px of table in a ${r.clientWidth} px box)`, `unreachable: ${show(r.unreachable)}`);
  if (r.overflows) {
    check(r.bar >= 8, `${testid} at ${width} px overflows its box and shows a scrollbar (${r.bar} px tall)`, `scrollbar height ${r.bar}`);
    check(r.position === 'sticky' && Math.abs(r.stickyLeft) <= 2 && r.stickyOnTop, `${testid} at ${width} px: the first column stays in place, on top, when scrolled right`, show(r));
  } else {
    ok(`${testid} at ${width} px fits its box (${r.scrollWidth} ≤ ${r.clientWidth} px): nothing to scroll`);
  }
  check(r.page <= 1, `${testid} at ${width} px: the page itself does not scroll sideways`, `page overflow ${r.page} px`);
}

async function headlineView() {
  const result = await api(`/api/studies/${STUDY}/result`);
  await open(`/#/studies/${STUDY}/table1`, 'table1');
  const found = await page.evaluate(() => {
    const el = window.__kf.one('[data-testid="headline"]');
    if (!el) return null;
    const top = (sel) => window.__kf.one(sel)?.getBoundingClientRect().top ?? null;
    return {
      data: { ...el.dataset },
      text: el.textContent,
      top: el.getBoundingClientRect().top,
      config: top('dl.kv'),
      tabs: top('nav.tabs'),
      table: top('table[data-testid="table1"]'),
      items: [...el.querySelectorAll('li[data-kind]')].map((li) => ({ ...li.dataset })),
    };
  });
  if (!check(found !== null, '[data-testid="headline"] on the study page')) return;
  check(found.top < found.config && found.top < found.tabs && found.top < found.table, 'the headline comes before the configuration, the tabs and Table 1', show(found));
  const v = result.verdict;
  if (!v || !v.rows?.length) {
    check(found.data.source === 'table1', 'without a verdict, the headline says it is from Table 1', show(found.data));
    return;
  }
  const best = v.rows.reduce((a, b) => (b.validation_rmse_deg < a.validation_rmse_deg ? b : a));
  check(
    found.data.bestFilter === best.filter && found.data.bestCalibration === best.calibration && Number(found.data.value) === best.validation_rmse_deg,
    `headline: best ${best.filter} × ${best.calibration}, ${best.validation_rmse_deg.toFixed(3)}° (the verdict's lowest validation mean)`,
    show(found.data),
  );
  check(
    Number(found.data.ciLow) === best.ci_low_deg && Number(found.data.ciHigh) === best.ci_high_deg && found.text.includes(`${best.ci_low_deg.toFixed(2)}–${best.ci_high_deg.toFixed(2)}`),
    `headline: its ${Math.round(v.confidence * 100)}% CI ${best.ci_low_deg.toFixed(2)}–${best.ci_high_deg.toFixed(2)}° shown`,
    show(found.text),
  );
  // The deciding differences: every one the verdict has, each marked as the verdict marks it.
  const wanted = v.differences.filter((d) => (d.kind === 'filter' && d.within === best.calibration && [d.a, d.b].includes(best.filter))
    || (d.kind === 'calibration' && d.within === best.filter && [d.a, d.b].includes(best.calibration)));
  const wrong = wanted.filter((d) => {
    const other = d.kind === 'filter' ? (d.a === best.filter ? d.b : d.a) : (d.a === best.calibration ? d.b : d.a);
    const item = found.items.find((i) => i.kind === d.kind && i.other === other);
    const sign = (d.kind === 'filter' ? d.a === best.filter : d.a === best.calibration) ? 1 : -1;
    return !item || item.resolved !== String(d.resolved) || Math.abs(Number(item.difference) - sign * d.difference_deg) > 1e-12;
  });
  check(
    wanted.length > 0 && !wrong.length && found.items.length === wanted.length,
    `headline: the ${wanted.length} differences that decide it, ${wanted.filter((d) => d.resolved).length} resolved, as the verdict says`,
    `${wrong.length} wrong of ${wanted.length}; items ${show(found.items)}`,
  );
  await screenshot('headline', { fullPage: false });
}

async function wideTablesView() {
  await open(`/#/studies/${STUDY}/table1`, 'table1');
  await checkWideTable('table1');
  await checkTableCsv('table1');
  await open(`/#/studies/${STUDY}/verdict`, 'verdict');
  await checkTableCsv('verdict');
  await checkTableCsv('verdict-differences');
}

async function parameterSummaryView() {
  const sets = await api(`/api/parameters?study=${STUDY}`);
  await open(`/#/studies/${STUDY}/parameters`, 'study-parameters');
  // An independent summary from the API's rows: the median of σ²g per filter × calibration × segment.
  const segmentsOf = new Map((await api('/api/trials')).map((t) => [t.id, t.summary.segments]));
  const groups = new Map();
  for (const set of sets) {
    (set.values.segments || []).forEach((seg, i) => {
      const key = `${set.filter}|${set.calibration}|${segmentsOf.get(set.trial_id)[i]}`;
      if (!groups.has(key)) groups.set(key, []);
      if (typeof seg.sigma2_g === 'number') groups.get(key).push(seg.sigma2_g);
    });
  }
  const shown = await page.evaluate(() => {
    const table = window.__kf.one('table[data-testid="parameter-summary"]');
    if (!table) return null;
    return [...table.tBodies[0].rows].map((tr) => ({ ...tr.dataset, sigma2_g: tr.querySelector('td[data-key="sigma2_g"]')?.dataset.median ?? null }));
  });
  if (!check(shown !== null, 'table[data-testid="parameter-summary"]')) return;
  check(shown.length === groups.size, `the summary has one row per filter × calibration × segment (${groups.size})`, `${shown.length} rows`);
  const bad = shown.filter((r) => {
    const values = [...(groups.get(`${r.filter}|${r.calibration}|${r.segment}`) || [])].sort((a, b) => a - b);
    const n = values.length;
    const median = n % 2 ? values[(n - 1) / 2] : (values[n / 2 - 1] + values[n / 2]) / 2;
    return r.sigma2_g === null || Math.abs(Number(r.sigma2_g) - median) > 1e-12 * Math.abs(median);
  });
  check(!bad.length, 'every σ²g median in the summary is the median of the API\'s values', show(bad.slice(0, 3)));
  const scales = await page.evaluate(() => Object.fromEntries(window.__kf.all('[data-plot^="parameter-"]').map((p) => [p.dataset.plot, p.dataset.scale])));
  check(scales['parameter-sigma2_g'] === 'logarithmic' && scales['parameter-tau_g'] === 'logarithmic', 'σ²g and τg are plotted on a log axis', show(scales));
  await expectPlot('parameter-sigma2_g');
  await checkTableCsv('parameter-summary');
  // The raw rows, behind the summary, number the starts as the API does (from 0).
  await page.locator('[data-testid="raw-parameters"] summary').first().click();
  const starts = await page.evaluate(() => {
    const table = window.__kf.one('table[data-testid="parameters"]');
    if (!table) return null;
    const col = [...table.tHead.rows[0].cells].findIndex((c) => /^Start/.test(c.textContent));
    return [...new Set([...table.tBodies[0].rows].map((tr) => Number(tr.cells[col].textContent)))].sort((a, b) => a - b);
  });
  const apiStarts = [...new Set(sets.map((s) => s.start))].sort((a, b) => a - b);
  check(JSON.stringify(starts) === JSON.stringify(apiStarts), `raw rows number the starts as the API does (${show(apiStarts)})`, show(starts));
}

async function overlaidTracesView() {
  const record = await api(`/api/studies/${STUDY}`);
  const filters = record.config.filters;
  const trial = (await api('/api/trials')).find((t) => t.id === record.trial_ids[0]);
  const calibration = record.config.calibrations[0];
  const segment = trial.summary.segments[0];
  await open(`/#/studies/${STUDY}/traces?filters=${filters.join('&filters=')}&calibration=${calibration}&segment=${segment}&opt_start=1&val_start=2`, 'traces');
  await expectPlot('traces');
  await expectPlot('traces-error');
  const series = await page.evaluate(() => ({
    traces: JSON.parse(window.__kf.one('[data-plot="traces"]').dataset.series),
    error: JSON.parse(window.__kf.one('[data-plot="traces-error"]').dataset.series),
    scores: [...document.querySelectorAll('[data-testid="trace-scores"] li')].map((li) => ({ ...li.dataset })),
  }));
  const estimates = series.traces.filter((l) => l.startsWith('estimate'));
  check(estimates.length === filters.length && series.error.length === filters.length, `${filters.length} filters overlaid, each with its error`, show(series));
  for (const filter of filters) {
    const t = await api(`/api/studies/${STUDY}/traces?filter=${filter}&calibration=${calibration}&segment=${segment}&opt_start=1&val_start=2`);
    const score = series.scores.find((s) => s.filter === filter);
    check(score && Number(score.rmse) === t.segments[0].rmse_deg, `${filter}: the RMSE shown is the API's (${t.segments[0].rmse_deg.toFixed(3)}°)`, show(score));
  }
  await screenshot('traces');
  await checkPlotDownloads('traces-error');
}

async function anovaNumbersView() {
  const { statistics } = await api(`/api/studies/${STUDY}/statistics`);
  await open(`/#/studies/${STUDY}/anova`, 'anova');
  const found = await page.evaluate(() => ({
    text: document.getElementById('view').innerText,
    cells: [...document.querySelectorAll('td[data-stat]')].map((td) => ({ stat: td.dataset.stat, value: Number(td.dataset.value), text: td.textContent.trim() })),
    overflow: document.documentElement.scrollWidth - document.documentElement.clientWidth,
  }));
  check(!found.text.includes('`'), 'no raw backticks in the ANOVA page', show(found.text.slice(Math.max(0, found.text.indexOf('`') - 60), found.text.indexOf('`') + 60)));
  // A p or W that is not 0 never reads as 0 and its shown value is within rounding of the API's.
  const bad = found.cells.filter((c) => {
    const shown = Number(c.text);
    if (!Number.isFinite(c.value)) return false;
    if (c.value === 0) return shown !== 0;
    return !(shown !== 0 && Math.abs(shown - c.value) <= Math.max(0.0005, 0.01 * Math.abs(c.value)));
  });
  const small = found.cells.filter((c) => c.value > 0 && c.value < 1e-3);
  check(found.cells.length > 0 && !bad.length, `${found.cells.length} p and W values shown faithfully (${small.length} below 0.001, in scientific notation: ${show(small.slice(0, 3).map((c) => c.text))})`, show(bad.slice(0, 4)));
  check(found.overflow <= 1, 'the ANOVA page does not overflow sideways', `${found.overflow} px`);
  const w = statistics.anova?.effects?.find((e) => e.mauchly?.applicable)?.mauchly.w;
  if (w !== undefined) note(`Mauchly's W of the first applicable effect: ${w}`);
  await checkTableCsv('anova');
}

async function plotDownloadsView() {
  await open(`/#/studies/${STUDY}/convergence`, 'convergence');
  await expectPlot('convergence');
  await checkPlotDownloads('convergence');
  await open(`/#/studies/${STUDY}/intervals`, 'intervals');
  await expectPlot('rmse-filter-calibration');
  await checkPlotDownloads('rmse-filter-calibration');
}

async function watchedStudyView() {
  const created = await fetch(`${BASE}/api/studies`, {
    method: 'POST',
    headers: { 'Content-Type': 'application/json' },
    body: JSON.stringify({ trials: [Number(TRIAL)], ...WATCHED_STUDY }),
  });
  const body = await created.json();
  if (!check(created.status === 202, 'a long study starts (by API)', show(body))) return;
  const id = body.id;
  await open(`/#/studies/${id}`, 'table1');
  const title = await page.evaluate(() => window.__kf.one('h1')?.textContent ?? '');
  check(title.includes(WATCHED_STUDY.name), 'the study page is titled with its name', show(title));
  const notes = await page.evaluate(() => window.__kf.one('[data-testid="study-notes"]')?.textContent ?? '');
  check(notes === WATCHED_STUDY.notes, 'and shows its notes, line break kept', show(notes));

  // Its convergence arrives live: the recorded generations grow without a reload.
  const loadsBefore = loads;
  const points = () => page.evaluate(() => Number(document.querySelector('[data-testid="live-summary"]')?.dataset.points ?? -1));
  const first = await points();
  try {
    await page.waitForFunction((n) => Number(document.querySelector('[data-testid="live-summary"]')?.dataset.points ?? -1) > n && window.__kf.plotReady('live-convergence'), first, { timeout: LIVE_TIMEOUT, polling: 100 });
    const later = await points();
    ok(`live convergence: ${first} → ${later} generations recorded while running`);
  } catch {
    fail(`live convergence: the recorded generations stayed at ${first} (API: ${show((await api(`/api/studies/${id}`)).progress)})`);
  }
  await screenshot('study-running', { fullPage: false });
  // Wait for some runs to finish, then cancel from the page.
  try {
    await page.waitForFunction(() => Number(document.querySelector('[data-testid="live-summary"]')?.dataset.done ?? 0) >= 1, null, { timeout: LIVE_TIMEOUT, polling: 100 });
  } catch {
    fail('no GA run of the watched study finished within the wait');
  }
  const state = (await api(`/api/studies/${id}`)).state;
  if (!check(state === 'running', `the watched study is still running before the cancel`, state)) return;
  await page.locator('[data-testid="cancel-study"]:visible').first().click();
  await page.waitForFunction(() => window.__kf.one('[data-testid="state"]')?.textContent === 'cancelled', null, { timeout: LIVE_TIMEOUT, polling: 100 });
  ok('cancelled from its page; the badge says so without a reload');
  check(loads === loadsBefore, 'no page reload while watching', `${loads - loadsBefore} loads`);

  // Partial results: exactly the runs the API says are done, with their costs.
  await open('/#/studies', 'studies');
  await open(`/#/studies/${id}`, 'table1');
  const runs = await api(`/api/studies/${id}/runs?history=true`);
  const done = runs.filter((r) => r.status === 'done');
  const rows = await page.evaluate(() => [...(window.__kf.one('table[data-testid="partial-runs"]')?.tBodies[0].rows ?? [])].filter((tr) => tr.dataset.runIndex).map((tr) => ({ run: Number(tr.dataset.runIndex), cost: Number(tr.querySelector('td[data-value]').dataset.value) })));
  const mismatched = done.filter((r) => !rows.some((row) => row.run === r.run_index && row.cost === r.best_cost));
  check(done.length > 0 && rows.length === done.length && !mismatched.length, `the cancelled study shows its ${done.length} finished runs with their best training cost`, `${rows.length} rows, ${mismatched.length} mismatched`);
  await expectPlot('live-convergence');
  await checkTableCsv('partial-runs');
  await screenshot('study-cancelled', { fullPage: false });

  // Rename it and change its notes from the page.
  await page.locator('[data-testid="edit-study-open"]:visible').first().click();
  const form = page.locator('form[data-testid="edit-study"]');
  await form.locator('input[name="name"]').fill('renamed in the browser');
  await form.locator('textarea[name="notes"]').fill('');
  await form.locator('button[type="submit"]').click();
  await page.waitForFunction(() => document.body.dataset.ready === 'true' && window.__kf.one('h1')?.textContent.includes('renamed in the browser'), null, { timeout: VIEW_TIMEOUT, polling: 100 });
  const renamed = await api(`/api/studies/${id}`);
  check(renamed.name === 'renamed in the browser' && renamed.notes === null, 'the edit form renamed it and cleared its notes (PATCH)', show({ name: renamed.name, notes: renamed.notes }));

  // Delete it from its page: back to the list, and gone from the API.
  await page.locator('[data-testid="delete-study"]:visible').first().click();
  await page.waitForFunction(() => document.body.dataset.view === 'studies' && document.body.dataset.ready === 'true', null, { timeout: VIEW_TIMEOUT, polling: 100 });
  const gone = await fetch(`${BASE}/api/studies/${id}`);
  check(gone.status === 404, 'deleted from its page: the API no longer has it, the page shows the list', String(gone.status));
}

/** Every view at 800 px: nothing wider than the window, wide tables reachable, plots drawn. */
async function narrowView() {
  await page.setViewportSize({ width: NARROW, height: 1000 });
  const routes = [
    ['/#/trials', 'trials'], ['/#/studies', 'studies'], [`/#/studies/${STUDY}/table1`, 'table1'], [`/#/studies/${STUDY}/verdict`, 'verdict'],
    [`/#/studies/${STUDY}/parameters`, 'study-parameters'], [`/#/studies/${STUDY}/traces`, 'traces'], [`/#/studies/${STUDY}/intervals`, 'intervals'],
    [`/#/studies/${STUDY}/convergence`, 'convergence'], [`/#/studies/${STUDY}/anova`, 'anova'], ['/#/parameters', 'parameters'],
  ];
  for (const [route, name] of routes) {
    await open(route, name);
    const r = await page.evaluate(() => {
      const d = document.documentElement;
      const wide = [...document.querySelectorAll('#view *')].filter((el) => {
        if (el.closest('.table-wrap') && !el.classList.contains('table-wrap')) return false;
        const rect = el.getBoundingClientRect();
        return rect.width > 0 && rect.right > d.clientWidth + 1;
      }).slice(0, 3).map((el) => `${el.tagName.toLowerCase()}.${el.className}`);
      return { overflow: d.scrollWidth - d.clientWidth, wide };
    });
    check(r.overflow <= 1 && !r.wide.length, `${name} at ${NARROW} px: nothing wider than the window`, `page overflow ${r.overflow} px; too wide: ${show(r.wide)}`);
  }
  await open(`/#/studies/${STUDY}/table1`, 'table1');
  await checkWideTable('table1');
  // Shown scrolled part-way, so the fixed segment column is seen over the scrolled columns.
  await page.evaluate(() => {
    const wrap = window.__kf.one('table[data-testid="table1"]').closest('.table-wrap');
    wrap.scrollIntoView({ block: 'end' });
    wrap.scrollLeft = wrap.scrollWidth / 2;
  });
  await screenshot('table1-800', { fullPage: false });
  await open(`/#/studies/${STUDY}/traces`, 'traces');
  await expectPlot('traces');
  await screenshot('traces-800', { fullPage: false });
  await page.setViewportSize({ width: WIDE, height: 900 });
}

// ---------------------------------------------------------------------------------------------
// Small things

async function uploadView() {
  if (!args['upload-valid'] || !args['upload-invalid']) {
    note('no --upload-valid/--upload-invalid directories: the upload form is not checked');
    return;
  }
  const before = await api('/api/trials');
  await open('/#/trials', 'trials');
  const form = page.locator('form[data-testid="upload-trial"]');
  if (!check((await form.count()) === 1, 'form[data-testid="upload-trial"]')) return;
  const input = form.locator('input[type="file"]');

  // The invalid trial: refused with the import's problem list, nothing stored.
  expectedHttpErrors = 1;
  await input.setInputFiles(resolve(args['upload-invalid']));
  await form.locator('button[type="submit"]').click();
  const error = page.locator('[data-testid="error"]');
  await error.first().waitFor({ timeout: VIEW_TIMEOUT });
  const text = await error.first().innerText();
  check(/imu\.csv/.test(text) && /abc/.test(text), 'the refused trial shows the problem with its file and value', show(text));
  check((await api('/api/trials')).length === before.length, 'the refused trial stored nothing');
  expectedHttpErrors = 0;
  await screenshot('trials-upload-refused', { fullPage: false });

  // The valid one: stored, and the list shows it.
  await input.setInputFiles(resolve(args['upload-valid']));
  await form.locator('button[type="submit"]').click();
  try {
    await page.waitForFunction(
      (n) => document.body.dataset.ready === 'true' && document.querySelectorAll('table[data-testid="trials"] tr[data-trial-id]').length === n,
      before.length + 1,
      { timeout: VIEW_TIMEOUT, polling: 100 },
    );
    ok(`the uploaded trial appears in the list (${before.length + 1} rows)`);
  } catch {
    fail('the uploaded trial did not appear in the list');
  }
  const after = await api('/api/trials');
  const added = after.filter((t) => !before.some((b) => b.id === t.id));
  check(added.length === 1 && added[0].source === 'upload', 'the API has the uploaded trial', show(added));
  if (added.length === 1) {
    const original = before.find((t) => t.id === Number(TRIAL));
    check(added[0].summary.samples === original?.summary.samples, 'with all its samples', show(added[0].summary));
  }
}

async function tokenView() {
  if (!args['token-base'] || !args.token) {
    note('no --token-base/--token: the token prompt is not checked');
    return;
  }
  const base = args['token-base'].replace(/\/+$/, '');
  // Without the token the API refuses; the page must ask for it, not fail.
  const refused = await fetch(`${base}/api/trials`);
  check(refused.status === 401, 'the guarded service refuses the API without a token', String(refused.status));
  expectedHttpErrors401 = 1;
  await page.goto(`${base}/#/trials`);
  const form = page.locator('form[data-testid="token-form"]');
  await form.waitFor({ timeout: VIEW_TIMEOUT });
  ok('the page asks for the token');
  expectedHttpErrors401 = 0;
  await form.locator('input[name="token"]').fill(args.token);
  await form.locator('button[type="submit"]').click();
  await page.waitForFunction(() => document.body.dataset.ready === 'true' && document.querySelector('table[data-testid="trials"]'), null, {
    timeout: VIEW_TIMEOUT,
  });
  ok('with the token the trials view loads');
  // A study on the guarded service, followed live through the token-carrying event stream
  // (read with fetch: EventSource cannot send the header).
  const headers = { Authorization: `Bearer ${args.token}`, 'Content-Type': 'application/json' };
  const trials = await (await fetch(`${base}/api/trials`, { headers })).json();
  const body = { trials: [trials[0].id], filters: ['local'], calibrations: ['cal1'], population: 16, generations: 150, seed: 9 };
  const created = await fetch(`${base}/api/studies`, { method: 'POST', headers, body: JSON.stringify(body) });
  if (!check(created.status === 202, 'a study starts on the guarded service', String(created.status))) return;
  const { id } = await created.json();
  await page.goto(`${base}/#/studies`);
  await page.waitForFunction(() => document.body.dataset.ready === 'true' && document.querySelector('table[data-testid="studies"]'), null, {
    timeout: VIEW_TIMEOUT,
  });
  ok('the token is kept for the session (studies view loads without asking again)');
  const stateOf = () => page.evaluate((sid) => document.querySelector(`tr[data-study-id="${sid}"] [data-testid="state"]`)?.textContent, id);
  const first = await stateOf();
  const loadsBefore = loads;
  try {
    await page.waitForFunction(
      (sid) => document.querySelector(`tr[data-study-id="${sid}"] [data-testid="state"]`)?.textContent === 'completed',
      id,
      { timeout: LIVE_TIMEOUT, polling: 50 },
    );
    if (first === 'completed') note(`study ${id} had completed before the page listed it: the token-carrying event stream was not needed`);
    else check(loads === loadsBefore, `study ${id} went from "${first}" to "completed" live, through the event stream with the token`);
  } catch {
    fail(`study ${id} on the guarded service did not reach "completed" on the page (first seen "${first}", now "${await stateOf()}")`);
  }
}

function sameSet(a, b) {
  const x = [...a].sort();
  const y = [...b].sort();
  return x.length === y.length && x.every((v, i) => v === y[i]);
}
function tally(values) {
  const out = {};
  for (const v of values) out[v] = (out[v] ?? 0) + 1;
  return out;
}

// ---------------------------------------------------------------------------------------------
// Run

let exitCode = 1;
try {
  current = 'setup';
  console.log('\n== setup');
  const study = await api(`/api/studies/${STUDY}`);
  if (study.state !== 'completed') throw new Error(`study ${STUDY} is ${study.state}, not completed`);
  ok(`study ${STUDY} is completed`);
  await launch();

  await view('trials', trialsView);
  await view('studies', studiesView);
  await view('table1', table1View);
  await view('study-parameters', studyParametersView);
  await view('traces', tracesView);
  await view('intervals', intervalsView);
  await view('convergence', convergenceView);
  await view('anova', anovaView);
  await view('parameters', parametersView);
  await view('headline', headlineView);
  await view('wide-tables', wideTablesView, 'table1');
  await view('parameter-summary', parameterSummaryView, 'study-parameters');
  await view('overlaid-traces', overlaidTracesView, 'traces');
  await view('anova-numbers', anovaNumbersView, 'anova');
  await view('plot-downloads', plotDownloadsView, 'convergence');
  await view('watched-study', watchedStudyView, 'study-running');
  await view('narrow', narrowView, 'table1-800');
  await view('live-study', liveStudy, 'studies-running');
  await view('upload', uploadView, 'trials-upload');
  await view('token', tokenView, 'token');
} catch (e) {
  fail(brief(e));
} finally {
  current = 'end';
  if (browser) await browser.close().catch(() => {});
  failures.push(...consoleErrors, ...pageErrors);
  console.log('\n== report');
  console.log(`  screenshots (${screenshots.length}) in ${SHOTS}: ${screenshots.map((p) => p.slice(SHOTS.length + 1)).join(', ')}`);
  for (const n of notes) console.log(`  note: ${n}`);
  if (failures.length) {
    console.log(`\nFAILED: ${failures.length} problem(s)`);
    for (const f of failures) console.log(`  - ${f}`);
  } else {
    console.log('\nPASSED: every view meets the contract; no console or page errors');
    exitCode = 0;
  }
}
process.exit(exitCode);
