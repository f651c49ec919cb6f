#!/usr/bin/env bash
# The page's third-party modules (three.js and the licence of the fflate copy it bundles), pinned
# by package.json / package-lock.json, live in vendor/ and are committed: a clone, the sdist and
# the wheel serve a working page with no node. This script is how vendor/ changes, and how it is
# checked:
#
#   bash service/web/install.sh           npm ci, then rewrite vendor/ from node_modules/
#   bash service/web/install.sh --check   npm ci, then fail unless vendor/ is exactly that
#
# npm ci verifies each tarball against the lock's integrity hash; vendor/MANIFEST.json records
# those hashes and each copied file's sha512, which tests/web/test_vendor.py holds the committed
# files to (against the tarballs themselves where npm's cache has them). To move to another
# version: edit package.json, `npm install --ignore-scripts`, run this, commit vendor/ with the lock.
set -euo pipefail
cd "$(dirname "$0")"

check=0
case "${1:-}" in
  --check) check=1 ;;
  "") ;;
  *) echo "usage: $0 [--check]" >&2; exit 2 ;;
esac

if ! command -v npm >/dev/null; then
  echo "install.sh: npm is needed to refresh or check vendor/ (the committed copies need none)" >&2
  exit 1
fi
npm ci --no-audit --no-fund --ignore-scripts --silent

# package, path in the package, path under vendor/
FILES=(
  "three build/three.module.js three.module.js"
  # three.module.js imports ./three.core.js, so both live side by side
  "three build/three.core.js three.core.js"
  "three examples/jsm/controls/OrbitControls.js addons/controls/OrbitControls.js"
  "three examples/jsm/loaders/GLTFLoader.js addons/loaders/GLTFLoader.js"
  "three examples/jsm/loaders/OBJLoader.js addons/loaders/OBJLoader.js"
  "three examples/jsm/loaders/STLLoader.js addons/loaders/STLLoader.js"
  "three examples/jsm/loaders/PLYLoader.js addons/loaders/PLYLoader.js"
  # GLTFLoader imports these two; BufferGeometryUtils is also used for the closedness check
  "three examples/jsm/utils/BufferGeometryUtils.js addons/utils/BufferGeometryUtils.js"
  "three examples/jsm/utils/SkeletonUtils.js addons/utils/SkeletonUtils.js"
  # fflate opens a .zip (a .gltf with its .bin and textures) in the browser for the preview
  "three examples/jsm/libs/fflate.module.js addons/libs/fflate.module.js"
  "three LICENSE THREE-LICENSE"
  # three's copy of fflate says "Licensed under MIT" without the text: the text from fflate itself
  "fflate LICENSE FFLATE-LICENSE"
)

stage=$(mktemp -d)
trap 'rm -rf "$stage"' EXIT
for entry in "${FILES[@]}"; do
  read -r pkg src dest <<<"$entry"
  mkdir -p "$stage/$(dirname "$dest")"
  cp "node_modules/$pkg/$src" "$stage/$dest"
done

STAGE="$stage" FILES_LIST="$(printf '%s\n' "${FILES[@]}")" node --input-type=module -e '
import { createHash } from "node:crypto";
import { readFileSync, writeFileSync } from "node:fs";
const lock = JSON.parse(readFileSync("package-lock.json", "utf8"));
const sri = (bytes) => `sha512-${createHash("sha512").update(bytes).digest("base64")}`;
const packages = {};
const files = {};
for (const line of process.env.FILES_LIST.trim().split("\n")) {
  const [pkg, src, dest] = line.split(" ");
  const locked = lock.packages[`node_modules/${pkg}`];
  const installed = JSON.parse(readFileSync(`node_modules/${pkg}/package.json`, "utf8"));
  if (!locked || locked.version !== installed.version) throw new Error(`${pkg}: node_modules is not the locked version`);
  packages[pkg] = { version: locked.version, integrity: locked.integrity, license: installed.license };
  files[dest] = { package: pkg, path: `package/${src}`, sha512: sri(readFileSync(`${process.env.STAGE}/${dest}`)) };
}
// three bundles its own fflate: the licence copied must be that version'"'"'s
const bundled = readFileSync(`${process.env.STAGE}/addons/libs/fflate.module.js`, "utf8").match(/version (\d+\.\d+\.\d+)/)?.[1];
if (bundled !== packages.fflate.version) throw new Error(`three bundles fflate ${bundled}; package.json pins ${packages.fflate.version}`);
const manifest = { note: "written by install.sh from package-lock.json; do not edit", packages, files };
writeFileSync(`${process.env.STAGE}/MANIFEST.json`, JSON.stringify(manifest, null, 2) + "\n");
'

if [ "$check" = 1 ]; then
  if ! diff -r "$stage" vendor >/dev/null; then
    diff -rq "$stage" vendor >&2 || true
    echo "install.sh --check: service/web/vendor/ is not what package-lock.json pins; run bash service/web/install.sh and commit vendor/" >&2
    exit 1
  fi
  echo "service/web/vendor: matches package-lock.json"
else
  rm -rf vendor
  cp -r "$stage" vendor
  chmod -R u+rwX,go+rX vendor
  echo "service/web/vendor: $(node -p "Object.entries(require('./vendor/MANIFEST.json').packages).map(([n, p]) => n + ' ' + p.version).join(', ')") copied; commit vendor/"
fi
