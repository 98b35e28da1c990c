// Runs the Khronos glTF validator (npm package "gltf-validator") on one .glb/.gltf file and prints
// a JSON summary: {"errors", "warnings", "infos", "hints", "messages": [...], "info": {...}}.
//   node tests/validate_gltf.mjs FILE
// Exit status 0 when the file was validated (whatever it found), 2 when it could not be.
import fs from 'node:fs';
import path from 'node:path';
import validator from 'gltf-validator';

const file = process.argv[2];
if (!file) {
  console.error('usage: node validate_gltf.mjs FILE');
  process.exit(2);
}
try {
  const bytes = new Uint8Array(fs.readFileSync(file));
  const report = await validator.validateBytes(bytes, {
    uri: path.basename(file),
    maxIssues: 100,
    externalResourceFunction: (uri) =>
      new Promise((resolve, reject) => {
        fs.readFile(path.resolve(path.dirname(file), decodeURIComponent(uri)), (err, data) =>
          err ? reject(err.toString()) : resolve(new Uint8Array(data)));
      }),
  });
  const issues = report.issues;
  console.log(JSON.stringify({
    errors: issues.numErrors,
    warnings: issues.numWarnings,
    infos: issues.numInfos,
    hints: issues.numHints,
    messages: issues.messages.map((m) => `${m.severity} ${m.code} ${m.pointer ?? ''} ${m.message}`),
    info: report.info,
  }, null, 1));
} catch (e) {
  console.error(String(e));
  process.exit(2);
}
