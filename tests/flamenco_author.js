// A small stand-in for Flamenco Manager's job-compiler runtime (its Goja globals: `author`,
// `path`, `frameChunker`, `shellSplit`, `formatTimestampLocal`, `print`), to run a job
// type of flamenco/ under node:
//
//   node tests/flamenco_author.js flamenco/firesmoke_case.js SETTINGS.json
//
// prints the compiled job's tasks and commands as JSON, or "error: ..." and exit 1 when
// compileJob throws. frameChunker follows Flamenco's (internal/manager/job_compilers/
// js_globals.go): explode "1-10,20..25" to frames, cut into chunks, merge each back, two
// consecutive frames as "a,b".
"use strict";
const fs = require("fs");
const vm = require("vm");
const posix = require("path").posix;

function explode(range) {
  const frames = new Set();
  for (const part of range.replaceAll("..", "-").split(",")) {
    const ends = part.split("-").map((v) => v.trim());
    if (ends.length > 2 || ends.some((v) => !/^-?\d+$/.test(v))) throw `invalid range "${range}": ${part}`;
    const a = parseInt(ends[0], 10), b = parseInt(ends[ends.length - 1], 10);
    for (let f = a; f <= b; f++) frames.add(f);
  }
  return [...frames].sort((x, y) => x - y);
}

function merge(frames) {
  const out = [];
  let start = frames[0], prev = frames[0];
  const flush = (a, b) => { if (a === b) out.push(`${a}`); else if (a + 1 === b) out.push(`${a}`, `${b}`); else out.push(`${a}-${b}`); };
  for (const f of frames.slice(1)) {
    if (f > prev + 1) { flush(start, prev); start = f; }
    prev = f;
  }
  flush(start, prev);
  return out.join(",");
}

function frameChunker(range, chunkSize) {
  range = `${range}`.trim();
  if (!range) throw `invalid range "${range}": empty range`;
  if (!(chunkSize >= 1)) throw `invalid chunk size, must be positive number: ${chunkSize}`;
  const frames = explode(range);
  const chunks = [];
  for (let i = 0; i < frames.length; i += chunkSize) chunks.push(merge(frames.slice(i, i + chunkSize)));
  return chunks;
}

function shellSplit(text) {
  const out = [];
  const re = /"((?:\\.|[^"])*)"|'([^']*)'|(\S+)/g;
  let m;
  while ((m = re.exec(text)) !== null) out.push(m[1] !== undefined ? m[1].replace(/\\(.)/g, "$1") : m[2] ?? m[3]);
  return out;
}

const pad = (n) => `${n}`.padStart(2, "0");
const author = {
  Task(name, type) {
    if (!`${name}`.trim() || !`${type}`.trim()) throw "author.Task(name, type): name and type are required";
    return { name, type, priority: 50, commands: [], dependencies: [],
             addCommand(c) { this.commands.push(c); }, addDependency(t) { this.dependencies.push(t); } };
  },
  Command(name, parameters, totalStepCount = 0) { return { name, parameters, totalStepCount }; },
};

const [script, settingsFile] = process.argv.slice(2);
const settings = JSON.parse(fs.readFileSync(settingsFile, "utf8"));
const job = { name: "test job", created: new Date(2025, 0, 2, 3, 4, 5), settings, tasks: [], addTask(t) { this.tasks.push(t); } };
const context = {
  author, frameChunker, shellSplit, print: (...a) => console.error(...a), alert: (...a) => console.error(...a),
  formatTimestampLocal: (d) => `${d.getFullYear()}-${pad(d.getMonth() + 1)}-${pad(d.getDate())}_${pad(d.getHours())}${pad(d.getMinutes())}${pad(d.getSeconds())}`,
  path: { basename: posix.basename, dirname: posix.dirname, join: posix.join,
          stem: (p) => posix.basename(p, posix.extname(p)) },
};
vm.createContext(context);
try {
  vm.runInContext(fs.readFileSync(script, "utf8") + "\n;this.JOB_TYPE = JOB_TYPE; this.compileJob = compileJob;", context,
                  { filename: script });
  context.compileJob(job);
} catch (exc) {
  console.log(`error: ${exc}`);
  process.exit(1);
}
console.log(JSON.stringify({
  label: context.JOB_TYPE.label,
  settings: job.settings,
  tasks: job.tasks.map((t) => ({ name: t.name, type: t.type, dependencies: t.dependencies.map((d) => d.name),
                                 commands: t.commands.map((c) => ({ name: c.name, parameters: c.parameters })) })),
}, null, 1));
