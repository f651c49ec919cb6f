// Validate GLB files with the Khronos glTF Validator; print one JSON report line per file.
// Usage: node validate_gltf.mjs FILE.glb [...]   (external URIs resolve next to each file)
import { readFile } from "node:fs/promises";
import path from "node:path";
import validator from "gltf-validator";

let failed = 0;
for (const file of process.argv.slice(2)) {
  const data = new Uint8Array(await readFile(file));
  const report = await validator.validateBytes(data, {
    uri: file,
    maxIssues: 50,
    externalResourceFunction: (uri) =>
      readFile(path.resolve(path.dirname(file), decodeURIComponent(uri))).then((b) => new Uint8Array(b)),
  });
  const issues = report.issues;
  const errors = issues.messages.filter((m) => m.severity === 0);
  if (issues.numErrors > 0) failed++;
  console.log(JSON.stringify({ file, errors: issues.numErrors, warnings: issues.numWarnings, messages: errors.slice(0, 10) }));
}
process.exit(failed ? 1 : 0);
