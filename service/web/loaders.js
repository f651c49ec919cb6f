// Reads a dropped file into a three.js object for the preview, in the engine's coordinates
// (glTF node transforms applied by the scene graph, nothing re-centred). Formats: GLB, glTF
// (embedded buffers), zip (a .gltf with its .bin and textures), OBJ, STL, PLY.

import { Group, LoadingManager, Mesh, MeshStandardMaterial, DoubleSide } from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OBJLoader } from 'three/addons/loaders/OBJLoader.js';
import { STLLoader } from 'three/addons/loaders/STLLoader.js';
import { PLYLoader } from 'three/addons/loaders/PLYLoader.js';
import { unzipSync } from 'three/addons/libs/fflate.module.js';

export const FORMATS = ['glb', 'gltf', 'zip', 'obj', 'stl', 'ply'];

/** Preview larger files than this only on request: parsing them would freeze the tab. */
export const PREVIEW_LIMIT_BYTES = 256 * 1024 * 1024;

export class PreviewError extends Error {}

/** three.js's GLTFLoader names the decoder it lacks; the page ships none of them. */
const COMPRESSION = {
  DRACOLoader: 'Draco mesh compression (KHR_draco_mesh_compression)',
  MeshoptDecoder: 'meshopt compression (EXT_meshopt_compression)',
  KTX2Loader: 'KTX2 textures (KHR_texture_basisu)',
};

/** The format from the first bytes, falling back to the file name's extension. */
export function sniffFormat(name, bytes) {
  const head = new TextDecoder('latin1').decode(bytes.subarray(0, Math.min(bytes.length, 512)));
  if (head.startsWith('glTF')) return 'glb';
  if (head.startsWith('PK\u0003\u0004')) return 'zip';
  if (/^ply\r?\n/.test(head)) return 'ply';
  if (head.trimStart().startsWith('{')) return 'gltf';
  const ext = (name.match(/\.([a-z0-9]+)$/i)?.[1] || '').toLowerCase();
  if (FORMATS.includes(ext)) return ext;
  return '';
}

const defaultMaterial = () => new MeshStandardMaterial({ color: 0xb8bcc4, roughness: 0.65, metalness: 0.05, side: DoubleSide });

function parseGltf(data, manager) {
  const loader = new GLTFLoader(manager);
  return loader.parseAsync(data, '').then((gltf) => gltf.scene || gltf.scenes?.[0] || new Group());
}

async function parseZip(bytes) {
  let entries;
  try {
    entries = unzipSync(bytes);
  } catch (err) {
    throw new PreviewError(`the zip cannot be opened (${err.message || err})`);
  }
  const names = Object.keys(entries).filter((n) => !n.endsWith('/') && !n.startsWith('__MACOSX/'));
  const main = names.find((n) => /\.gltf$/i.test(n)) || names.find((n) => /\.glb$/i.test(n));
  if (!main) throw new PreviewError('the zip holds no .gltf or .glb file');
  const dir = main.includes('/') ? main.slice(0, main.lastIndexOf('/') + 1) : '';
  const urls = new Map();
  for (const n of names) {
    const rel = n.startsWith(dir) ? n.slice(dir.length) : n;
    urls.set(rel, URL.createObjectURL(new Blob([entries[n]])));
  }
  const manager = new LoadingManager();
  manager.setURLModifier((url) => {
    if (url.startsWith('data:') || url.startsWith('blob:')) return url;
    let rel = url;
    try { rel = decodeURIComponent(url); } catch { /* keep */ }
    rel = rel.replace(/^\.\//, '').replace(/^\/+/, '');
    return urls.get(rel) || urls.get(rel.split('/').pop()) || url;
  });
  try {
    const data = /\.glb$/i.test(main) ? entries[main].buffer : new TextDecoder().decode(entries[main]);
    return await parseGltf(data, manager);
  } finally {
    // The loader has fetched everything once parse resolves; textures keep their own copies.
    setTimeout(() => urls.forEach((u) => URL.revokeObjectURL(u)), 10_000);
  }
}

function meshFromGeometry(geometry) {
  if (!geometry.index && geometry.attributes.position.count < 3) throw new PreviewError('no triangles');
  if (!geometry.attributes.normal) geometry.computeVertexNormals();
  const material = defaultMaterial();
  if (geometry.attributes.color) material.vertexColors = true;
  const group = new Group();
  group.add(new Mesh(geometry, material));
  return group;
}

/**
 * @param {File} file
 * @returns {Promise<{object: import('three').Object3D, format: string}>}
 */
export async function loadFile(file) {
  if (file.size > PREVIEW_LIMIT_BYTES) throw new PreviewError('the file is too big to preview in the browser');
  const buffer = await file.arrayBuffer();
  const bytes = new Uint8Array(buffer);
  const format = sniffFormat(file.name, bytes);
  let object;
  try {
    switch (format) {
      case 'glb': object = await parseGltf(buffer); break;
      case 'gltf': object = await parseGltf(new TextDecoder().decode(bytes)); break;
      case 'zip': object = await parseZip(bytes); break;
      case 'obj': {
        object = new OBJLoader().parse(new TextDecoder().decode(bytes));
        object.traverse((o) => { if (o.isMesh) o.material = defaultMaterial(); });
        break;
      }
      case 'stl': object = meshFromGeometry(new STLLoader().parse(buffer)); break;
      case 'ply': object = meshFromGeometry(new PLYLoader().parse(buffer)); break;
      default: throw new PreviewError('the browser does not recognise this file type');
    }
  } catch (err) {
    if (err instanceof PreviewError) throw err;
    const compressed = Object.entries(COMPRESSION).find(([decoder]) => String(err.message).includes(decoder));
    if (compressed) throw new PreviewError(`it uses ${compressed[1]}, which this page cannot decode`);
    throw new PreviewError(`the browser cannot read it as ${format.toUpperCase()} (${err.message || err})`);
  }
  let meshes = 0;
  object.traverse((o) => { if (o.isMesh) meshes += 1; });
  if (!meshes) throw new PreviewError('no triangle mesh found in it');
  return { object, format };
}
