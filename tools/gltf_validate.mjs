#!/usr/bin/env node
// Validate glTF/GLB files with the official Khronos glTF-Validator (npm
// `gltf-validator`, pinned in package.json) and print one JSON report.
//
// Usage: node tools/gltf_validate.mjs FILE [FILE ...]
//
// Output (stdout, one JSON document):
//   {"validatorVersion": "...", "files": [
//      {"path": "...", "numErrors": 0, "numWarnings": 1, "numInfos": 0, "numHints": 0,
//       "messages": [{"code": "...", "severity": 1, "severityName": "warning",
//                     "message": "...", "pointer": "..."}], "error": null}]}
// `error` is a string when the validator could not read the file at all (for
// example, neither glTF nor GLB); such a file also counts one error.
// Exit status: 0 when every file has zero errors, 1 otherwise, 2 on bad usage.
import { readFile } from "node:fs/promises";
import path from "node:path";
import validator from "gltf-validator";

const SEVERITY = ["error", "warning", "info", "hint"];

async function validateOne(file) {
  const bytes = new Uint8Array(await readFile(file));
  try {
    const report = await validator.validateBytes(bytes, {
      uri: path.basename(file),
      maxIssues: 0, // unlimited: a test failure should show every message
      writeTimestamp: false,
      // Resolve external URIs next to the file, so a .gltf with sidecar files is
      // validated completely instead of being reported as unloadable.
      externalResourceFunction: async (uri) =>
        new Uint8Array(await readFile(path.resolve(path.dirname(file), decodeURIComponent(uri)))),
    });
    const issues = report.issues;
    return {
      path: file,
      numErrors: issues.numErrors,
      numWarnings: issues.numWarnings,
      numInfos: issues.numInfos,
      numHints: issues.numHints,
      messages: issues.messages.map((m) => ({ ...m, severityName: SEVERITY[m.severity] })),
      error: null,
    };
  } catch (err) {
    return {
      path: file,
      numErrors: 1,
      numWarnings: 0,
      numInfos: 0,
      numHints: 0,
      messages: [],
      error: String(err),
    };
  }
}

const files = process.argv.slice(2);
if (files.length === 0) {
  process.stderr.write("usage: node tools/gltf_validate.mjs FILE [FILE ...]\n");
  process.exit(2);
}
const results = [];
for (const file of files) {
  results.push(await validateOne(file));
}
process.stdout.write(JSON.stringify({ validatorVersion: validator.version(), files: results }) + "\n");
process.exit(results.every((r) => r.numErrors === 0) ? 0 : 1);
