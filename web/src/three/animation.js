/**
 * A decoded .vhma animation for three.js's animation system: a `Mesh` (or `Points`) with one morph
 * target per decoded frame, driven by an `AnimationClip` on `.morphTargetInfluences` that a standard
 * `AnimationMixer` plays.
 *
 * three.js's own morph targets make every vertex loop over all the targets (one uniform and two
 * texture reads per target and vertex, whatever the influences): with one target per frame that is
 * the whole animation read per vertex per render. Here the frames (float32 positions and octahedral
 * 16-bit vertex normals: one 16-byte texel a point and frame) sit in one integer texture and the
 * vertex shader reads only the frames whose influence is not 0 (at most four: two while a clip
 * blends two frames, four while two actions cross-fade), which `onBeforeRender` picks from
 * `morphTargetInfluences`. Nothing is uploaded per displayed frame but
 * those four indices and weights. The mesh's `getVertexPosition` (raycasting, tests) applies the same
 * influences on the CPU.
 * @module three/animation
 */
import { InvalidInputError } from '../errors.js';
import {
  AnimationClip, BufferGeometry, DataTexture, InterpolateDiscrete, Mesh, MeshDepthMaterial, MeshDistanceMaterial,
  NearestFilter, NumberKeyframeTrack, Points, RGBAIntegerFormat, Sphere, UnsignedIntType, Vector3, Vector4,
} from 'three';

/** The most frames the vertex shader blends at once. */
export const MAX_BLEND = 4;
/** The frames texture's largest side (what WebGL 2 implementations give at least, in practice). */
const TEXTURE_SIZE = 4096;

/**
 * An `AnimationClip` showing morph target `i` at time `i / fps` (one track per target, as three.js's
 * `AnimationClip.CreateFromMorphTargetSequence`, with the times from the frame index).
 * @param {string} name
 * @param {number} F morph targets, named `frame0` ... `frame{F-1}`
 * @param {number} fps
 * @param {boolean} loop whether the last frame blends back into the first over one more frame
 * @param {boolean} discrete whether each frame holds until the next (else linear blends)
 */
export function morphSequenceClip(name, F, fps, loop, discrete) {
  const tracks = [];
  for (let i = 0; i < F; i++) {
    /** @type {[number, number][]} key: frame index, influence */
    const keys = [];
    if (i > 0) keys.push([i - 1, 0]);
    else if (loop && F > 1) keys.push([0, 1]);
    if (i > 0 || !loop || F === 1) keys.push([i, 1]);
    if (i + 1 < F) keys.push([i + 1, 0]);
    if (loop) {
      if (i === 0 && F > 2) keys.push([F - 1, 0]);
      if (i === 0 || i === F - 1) keys.push([F, i === 0 ? 1 : 0]);
    }
    const unique = keys.filter((k, n) => n === 0 || k[0] !== keys[n - 1][0]);
    tracks.push(new NumberKeyframeTrack(`.morphTargetInfluences[frame${i}]`, unique.map((k) => k[0] / fps), unique.map((k) => k[1]),
      discrete ? InterpolateDiscrete : undefined));
  }
  return new AnimationClip(name, loop ? F / fps : (F - 1) / fps, tracks);
}

// One texel per point and frame: the position's float32 bits in x, y, z (an integer texture keeps
// every bit), the vertex normal in w (octahedral, two signed 16-bit halves).
const VERTEX_PARS = /* glsl */`
uniform highp usampler2D vhmaFrames;
uniform int vhmaStride;
uniform ivec4 vhmaIndex;
uniform vec4 vhmaWeight;
uniform int vhmaCount;
uniform float vhmaBase;
uvec4 vhmaTexel(int k) {
  int w = textureSize(vhmaFrames, 0).x;
  int i = vhmaIndex[k] * vhmaStride + gl_VertexID;
  return texelFetch(vhmaFrames, ivec2(i % w, i / w), 0);
}
vec3 vhmaNormal(uint bits) {
  vec2 e = unpackSnorm2x16(bits);
  vec3 n = vec3(e, 1.0 - abs(e.x) - abs(e.y));
  float t = max(-n.z, 0.0);
  n.x += n.x >= 0.0 ? -t : t;
  n.y += n.y >= 0.0 ? -t : t;
  return normalize(n);
}
// a loop bound the same for every vertex: a software rasterizer's SIMD lanes leave it together
vec3 vhmaPosition(vec3 base) {
  vec3 r = base * vhmaBase;
  for (int k = 0; k < ${MAX_BLEND}; k++) {
    if (k >= vhmaCount) break;
    r += vhmaWeight[k] * uintBitsToFloat(vhmaTexel(k).xyz);
  }
  return r;
}
void vhmaBlend(vec3 basePosition, vec3 baseNormal, out vec3 position, out vec3 normal) {
  position = basePosition * vhmaBase;
  normal = baseNormal * vhmaBase;
  for (int k = 0; k < ${MAX_BLEND}; k++) {
    if (k >= vhmaCount) break;
    uvec4 t = vhmaTexel(k);
    position += vhmaWeight[k] * uintBitsToFloat(t.xyz);
    normal += vhmaWeight[k] * vhmaNormal(t.w);
  }
}
`;

/**
 * A unit vector as two signed 16-bit halves of its octahedral map (GLSL's packSnorm2x16 order:
 * the first coordinate in the low half).
 * @param {number} x @param {number} y @param {number} z
 */
function octahedral(x, y, z) {
  const l1 = Math.abs(x) + Math.abs(y) + Math.abs(z) || 1;
  let u = x / l1, v = y / l1;
  if (z < 0) {
    const pu = u;
    u = (1 - Math.abs(v)) * (pu >= 0 ? 1 : -1);
    v = (1 - Math.abs(pu)) * (v >= 0 ? 1 : -1);
  }
  const q = (t) => Math.round(Math.max(-1, Math.min(1, t)) * 32767) & 0xffff;
  return (q(u) | (q(v) << 16)) >>> 0;
}

/**
 * The material, drawing its vertices (and, with `normals`, its normals) at the blend of frames
 * the uniforms name.
 * @template {import('three').Material} M
 * @param {M} material
 * @param {Record<string, {value: any}>} uniforms
 * @param {boolean} normals whether to blend the normals too
 * @returns {M}
 */
function blending(material, uniforms, normals) {
  const previous = material.onBeforeCompile;
  const previousKey = material.customProgramCacheKey;
  material.onBeforeCompile = (shader, renderer) => {
    previous.call(material, shader, renderer);
    Object.assign(shader.uniforms, uniforms);
    let vs = shader.vertexShader.replace('#include <common>', `#include <common>\n${VERTEX_PARS}`);
    // the normal chunk comes first (where the material has normals): one read per frame for both
    if (normals) {
      vs = vs.replace('#include <beginnormal_vertex>',
        '#include <beginnormal_vertex>\nvec3 vhmaP;\nvhmaBlend(vec3(position), objectNormal, vhmaP, objectNormal);\n#define VHMA_POSITION');
    }
    vs = vs.replace('#include <begin_vertex>',
      '#include <begin_vertex>\n#ifdef VHMA_POSITION\ntransformed = vhmaP;\n#else\ntransformed = vhmaPosition(transformed);\n#endif');
    shader.vertexShader = vs;
  };
  material.customProgramCacheKey = () => `${previousKey.call(material)}|vhma-frames${normals ? '+normals' : ''}`;
  return material;
}

/**
 * @typedef {object} AnimationOptions
 * @property {'linear'|'discrete'} [interpolation] between two frames: their linear blend (the
 *   default) or the earlier frame
 * @property {boolean} [loop] the clip lasts `F / fps` and blends the last frame back into the first
 *   (the default, as the player's clock wraps), or, false, lasts `(F - 1) / fps` and ends on the last
 * @property {import('three').Material} [material] cloned (the clone draws the blend): default the
 *   player's material
 * @property {string} [name] the clip's name (default 'vhma')
 */

/**
 * The mesh (or points) with the decoded frames as morph targets, and the clip that plays them.
 * @param {{frames: Float32Array[], normals: Float32Array[], fps: number, object: Mesh|Points}} decoded
 *   every frame's positions (3 per point) and, for meshes, vertex normals; the player's object (its
 *   index, rest positions and material)
 * @param {AnimationOptions} [options]
 * @returns {{mesh: Mesh|Points, clip: AnimationClip, animations: AnimationClip[], uniforms: Record<string, {value: any}>}}
 *   and the vertex shader's uniforms (`vhmaIndex`, `vhmaWeight`: the frames blended and their weights)
 */
export function createAnimation(decoded, options = {}) {
  const { frames, normals, fps, object } = decoded;
  const F = frames.length;
  const m = frames[0].length / 3;
  const withNormals = object.isMesh === true;
  // the frames as texels, one per point, frame after frame
  const stride = m;
  const width = Math.min(TEXTURE_SIZE, stride * F);
  const height = Math.ceil((stride * F) / width);
  if (height > TEXTURE_SIZE) {
    throw new InvalidInputError(`${F} frames of ${m} points: more than a ${TEXTURE_SIZE} x ${TEXTURE_SIZE} texture holds (${Math.floor((TEXTURE_SIZE * TEXTURE_SIZE) / stride)} frames); play it with VhmaPlayer.update`);
  }
  const texels = new Uint32Array(4 * width * height);
  const bits = new Float32Array(texels.buffer);
  const lo = new Vector3(Infinity, Infinity, Infinity), hi = new Vector3(-Infinity, -Infinity, -Infinity);
  for (let f = 0; f < F; f++) {
    const p = frames[f], n = normals[f];
    let o = 4 * f * stride;
    for (let v = 0; v < m; v++, o += 4) {
      const x = p[3 * v], y = p[3 * v + 1], z = p[3 * v + 2];
      bits[o] = x; bits[o + 1] = y; bits[o + 2] = z;
      if (x < lo.x) lo.x = x; if (y < lo.y) lo.y = y; if (z < lo.z) lo.z = z;
      if (x > hi.x) hi.x = x; if (y > hi.y) hi.y = y; if (z > hi.z) hi.z = z;
      if (withNormals) texels[o + 3] = octahedral(n[3 * v], n[3 * v + 1], n[3 * v + 2]);
    }
  }
  const texture = new DataTexture(texels, width, height, RGBAIntegerFormat, UnsignedIntType);
  texture.internalFormat = 'RGBA32UI';
  texture.magFilter = texture.minFilter = NearestFilter;
  texture.needsUpdate = true;

  const uniforms = {
    vhmaFrames: { value: texture },
    vhmaStride: { value: stride },
    vhmaIndex: { value: new Int32Array(MAX_BLEND) },
    vhmaWeight: { value: new Vector4() },
    vhmaCount: { value: 0 },
    vhmaBase: { value: 1 },
  };
  const geometry = new BufferGeometry();
  const base = object.geometry;
  geometry.setAttribute('position', base.attributes.position.clone());
  if (base.index) geometry.setIndex(base.index);
  if (withNormals) geometry.setAttribute('normal', base.attributes.normal.clone());
  // every frame inside: frustum culling never drops a frame
  geometry.boundingSphere = new Sphere(lo.clone().add(hi).multiplyScalar(0.5), 0);
  for (const p of frames) {
    for (let v = 0; v < m; v++) {
      const dx = p[3 * v] - geometry.boundingSphere.center.x, dy = p[3 * v + 1] - geometry.boundingSphere.center.y, dz = p[3 * v + 2] - geometry.boundingSphere.center.z;
      geometry.boundingSphere.radius = Math.max(geometry.boundingSphere.radius, Math.sqrt(dx * dx + dy * dy + dz * dz));
    }
  }
  const material = blending((options.material ?? object.material).clone(), uniforms, withNormals);
  const mesh = withNormals ? new Mesh(geometry, material) : new Points(geometry, material);
  mesh.name = object.name;
  mesh.customDepthMaterial = blending(new MeshDepthMaterial(), uniforms, false);
  mesh.customDistanceMaterial = blending(new MeshDistanceMaterial(), uniforms, false);
  /** @type {number[]} */
  mesh.morphTargetInfluences = new Array(F).fill(0);
  mesh.morphTargetInfluences[0] = 1;
  mesh.morphTargetDictionary = Object.fromEntries(frames.map((_, i) => [`frame${i}`, i]));

  // the (at most MAX_BLEND) largest influences that are not 0, to the uniforms
  const index = uniforms.vhmaIndex.value, weight = uniforms.vhmaWeight.value;
  const w = new Float64Array(MAX_BLEND);
  const pick = () => {
    const influences = mesh.morphTargetInfluences;
    let n = 0, sum = 0;
    for (let i = 0; i < influences.length; i++) {
      const x = influences[i];
      if (x === 0) continue;
      if (n < MAX_BLEND) { index[n] = i; w[n++] = x; continue; }
      let k = 0; // else replace the smallest kept
      for (let j = 1; j < MAX_BLEND; j++) if (Math.abs(w[j]) < Math.abs(w[k])) k = j;
      if (Math.abs(x) > Math.abs(w[k])) { index[k] = i; w[k] = x; }
    }
    for (let k = n; k < MAX_BLEND; k++) { index[k] = 0; w[k] = 0; }
    uniforms.vhmaCount.value = n;
    for (let k = 0; k < MAX_BLEND; k++) sum += w[k];
    weight.set(w[0], w[1], w[2], w[3]);
    uniforms.vhmaBase.value = 1 - sum; // the rest position's share, as three.js's absolute morph targets
  };
  mesh.onBeforeRender = pick;
  mesh.onBeforeShadow = pick;
  const rest = new Vector3();
  /**
   * The blended position of vertex `k`, as the vertex shader computes it (in float64).
   * @param {number} k
   * @param {Vector3} target
   */
  mesh.getVertexPosition = (k, target) => {
    pick();
    rest.fromBufferAttribute(geometry.attributes.position, k);
    target.copy(rest).multiplyScalar(uniforms.vhmaBase.value);
    for (let j = 0; j < MAX_BLEND; j++) {
      if (w[j] === 0) continue;
      const p = frames[index[j]];
      target.x += w[j] * p[3 * k]; target.y += w[j] * p[3 * k + 1]; target.z += w[j] * p[3 * k + 2];
    }
    return target;
  };
  geometry.addEventListener('dispose', () => texture.dispose());
  const clip = morphSequenceClip(options.name ?? 'vhma', F, fps, options.loop ?? true, options.interpolation === 'discrete');
  return { mesh, clip, animations: [clip], uniforms };
}

