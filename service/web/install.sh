#!/usr/bin/env bash
# Install the page's third-party modules (three.js, pinned in package.json / package-lock.json)
# and copy the files the page imports into vendor/, which the service serves at /static/vendor/.
# Nothing here is committed: vendor/ and node_modules/ are gitignored. Needs node + npm, and the
# npm registry (or a mirror / cache) once; the page itself then works with no internet.
set -euo pipefail
cd "$(dirname "$0")"

if [ -f package-lock.json ]; then
  npm ci --no-audit --no-fund --ignore-scripts
else
  npm install --no-audit --no-fund --ignore-scripts
fi

src=node_modules/three
rm -rf vendor
mkdir -p vendor/addons/controls vendor/addons/loaders vendor/addons/utils vendor/addons/libs

# three.module.js imports ./three.core.js, so both live side by side.
cp "$src/build/three.module.js" "$src/build/three.core.js" vendor/
cp "$src/examples/jsm/controls/OrbitControls.js" vendor/addons/controls/
for f in GLTFLoader OBJLoader STLLoader PLYLoader; do
  cp "$src/examples/jsm/loaders/$f.js" vendor/addons/loaders/
done
# GLTFLoader imports these two; BufferGeometryUtils is also used for the closedness check.
cp "$src/examples/jsm/utils/BufferGeometryUtils.js" "$src/examples/jsm/utils/SkeletonUtils.js" vendor/addons/utils/
# fflate opens a .zip (a .gltf with its .bin and textures) in the browser for the preview.
cp "$src/examples/jsm/libs/fflate.module.js" vendor/addons/libs/
cp "$src/LICENSE" vendor/THREE-LICENSE

version=$(node -p "require('./$src/package.json').version")
echo "three $version" > vendor/VERSION
echo "service/web/vendor: three $version installed"
