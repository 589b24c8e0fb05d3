// Compiles one WGSL file with Dawn's Tint (npm `webgpu`, Dawn's null backend, WebGPU's default limits):
// the module, then a compute pipeline for each entry point that shaders.json beside it lists.
// One file per process: one process over many files hung here. Prints `PASS FILE: ...` or one
// `FAIL FILE:LINE:COL: message` per error, and exits 1 on any.
// Usage: node scripts/tint-check.mjs DIR/NAME.wgsl   (DIR from `pcr-gpu shaders --out DIR`;
// the package from scripts/tint-setup, found through TINT_DIR, default .tint)
import { readFileSync } from 'node:fs';
import { basename, dirname, join, resolve } from 'node:path';
import { pathToFileURL, fileURLToPath } from 'node:url';

const file = process.argv[2];
if (!file) {
  console.error('usage: node scripts/tint-check.mjs DIR/NAME.wgsl');
  process.exit(2);
}
const here = dirname(fileURLToPath(import.meta.url));
const tint = resolve(process.env.TINT_DIR || join(here, '..', '.tint'));
const { create, globals } = await import(pathToFileURL(join(tint, 'node_modules', 'webgpu', 'index.js')).href);
Object.assign(globalThis, globals);

const name = basename(file);
const code = readFileSync(file, 'utf8');
const index = JSON.parse(readFileSync(join(dirname(file), 'shaders.json'), 'utf8'));
const entry = index.find((e) => e.file === name);
if (!entry) {
  console.log(`FAIL ${name}: not listed in shaders.json`);
  process.exit(1);
}
const adapter = await create(['backend=null']).requestAdapter();
const device = await adapter.requestDevice();
const failures = [];
device.pushErrorScope('validation');
const module = device.createShaderModule({ code });
const info = await module.getCompilationInfo();
for (const m of info.messages.filter((m) => m.type === 'error')) {
  failures.push(`${name}:${m.lineNum}:${m.linePos}: ${m.message}`);
}
const moduleError = await device.popErrorScope();
if (moduleError && failures.length === 0) failures.push(`${name}: ${moduleError.message}`);
if (failures.length === 0) {
  for (const ep of entry.entries) {
    try {
      await device.createComputePipelineAsync({ layout: 'auto', compute: { module, entryPoint: ep } });
    } catch (e) {
      failures.push(`${name}: entry point ${ep}: ${String(e.message || e).split('\n').join(' ')}`);
    }
  }
}
device.destroy();
if (failures.length) {
  for (const f of failures) console.log(`FAIL ${f}`);
  process.exit(1);
}
console.log(`PASS ${name}: module and ${entry.entries.length} compute pipeline(s)`);
process.exit(0);
