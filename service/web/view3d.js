// Everything of the page that needs three.js, behind one module that app.js imports dynamically:
// when the vendored modules cannot be loaded (a broken install, a proxy blocking /static/vendor/),
// the import fails and the page goes on without its 3D view: upload and fracture still work.

export { Viewer, webglAvailable } from './viewer.js';
export { loadFile } from './loaders.js';
export { analyseObject } from './meshcheck.js';
export { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
