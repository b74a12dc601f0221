// What three.js shows: the world-space vertex positions of a glTF's meshes at given times, as three.js's
// GLTFLoader, AnimationMixer and Mesh.getVertexPosition (morph targets, then skinning) compute them.
//
//   node web/scripts/threejs-bake.mjs FILE.glb|FILE.gltf TIMES_JSON [CLIP_INDEX]
//
// prints one JSON object on stdout: {"times": [...], "points": N, "frames": [[x, y, z, ...], ...]}
// (each frame the meshes' vertices in scene order, flattened). Images and textures are left out before
// loading (Node has no image decoder; they do not move vertices). Used by tests/test_threejs_bound.py.
import * as THREE from 'three';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';
import { readFileSync } from 'node:fs';

// three.js's FileLoader reports progress with the browser's ProgressEvent, which Node lacks
globalThis.ProgressEvent ??= class ProgressEvent {
  constructor(type, init = {}) { this.type = type; Object.assign(this, init); }
};

const [file, timesJson, clipArg] = process.argv.slice(2);
if (!file || !timesJson) {
  console.error('usage: node threejs-bake.mjs FILE TIMES_JSON [CLIP_INDEX]');
  process.exit(2);
}
const times = JSON.parse(timesJson);
const clipIndex = clipArg === undefined ? 0 : Number(clipArg);

/** The document as glTF JSON with its buffers as data URIs and no images (Node decodes none). */
function asGltfText(path) {
  const bytes = readFileSync(path);
  let doc;
  let bin = null;
  if (bytes.readUInt32LE(0) === 0x46546c67) {
    const jsonLength = bytes.readUInt32LE(12);
    doc = JSON.parse(bytes.subarray(20, 20 + jsonLength).toString('utf8'));
    const at = 20 + jsonLength;
    if (at + 8 <= bytes.length) bin = bytes.subarray(at + 8, at + 8 + bytes.readUInt32LE(at));
  } else {
    doc = JSON.parse(bytes.toString('utf8'));
  }
  (doc.buffers || []).forEach((buffer, i) => {
    if (buffer.uri === undefined && i === 0 && bin) {
      buffer.uri = 'data:application/octet-stream;base64,' + Buffer.from(bin).toString('base64');
    } else if (buffer.uri !== undefined && !buffer.uri.startsWith('data:')) {
      const near = new URL(buffer.uri, 'file://' + path);
      buffer.uri = 'data:application/octet-stream;base64,' + readFileSync(near).toString('base64');
    }
  });
  delete doc.images;
  delete doc.textures;
  delete doc.samplers;
  for (const material of doc.materials || []) {
    const keep = { name: material.name };
    if (material.pbrMetallicRoughness && material.pbrMetallicRoughness.baseColorFactor) {
      keep.pbrMetallicRoughness = { baseColorFactor: material.pbrMetallicRoughness.baseColorFactor };
    }
    Object.keys(material).forEach((k) => delete material[k]);
    Object.assign(material, keep);
  }
  return JSON.stringify(doc);
}

const gltf = await new Promise((resolve, reject) => new GLTFLoader().parse(asGltfText(file), '', resolve, reject));
const scene = gltf.scene;
const meshes = [];
scene.traverse((o) => { if (o.isMesh || o.isPoints) meshes.push(o); });
const clip = gltf.animations[clipIndex];
const mixer = new THREE.AnimationMixer(scene);
if (clip) {
  const action = mixer.clipAction(clip);
  action.setLoop(THREE.LoopOnce, 1);
  action.clampWhenFinished = true;
  action.play();
}
const v = new THREE.Vector3();
const frames = [];
let points = 0;
for (const t of times) {
  mixer.setTime(t);
  scene.updateMatrixWorld(true);
  const out = [];
  for (const mesh of meshes) {
    const n = mesh.geometry.attributes.position.count;
    for (let i = 0; i < n; i++) {
      mesh.getVertexPosition(i, v);
      v.applyMatrix4(mesh.matrixWorld);
      out.push(v.x, v.y, v.z);
    }
  }
  points = out.length / 3;
  frames.push(out);
}
process.stdout.write(JSON.stringify({ times, points, frames }));
