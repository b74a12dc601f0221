// The AnimationClip of a decoded file, played by three.js's own AnimationMixer: at each frame's time
// the mesh is that decoded frame (the last one included), between two frames their blend; and which
// faces the player draws.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { createServer } from 'node:http';
import { fileURLToPath } from 'node:url';
import { AnimationMixer, BackSide, DoubleSide, FrontSide, LoopOnce, Vector3 } from 'three';
import { openVhma } from '../src/index.js';
import { loadDracoDecoder } from '../src/node.js';
import { VhmaLoader, VhmaPlayer } from '../src/three/VhmaLoader.js';
import { MAX_BLEND } from '../src/three/animation.js';
import { visibleSide } from '../src/three/sides.js';

const dir = fileURLToPath(new URL('../../format_spec/vectors/', import.meta.url));
const draco = await loadDracoDecoder();
const bytes = new Uint8Array(readFileSync(`${dir}tube-low-rank-bcc.vhma`)); // 20 frames at 24 fps, faces
const file = await openVhma(bytes, { draco });
const F = file.nFrames, m = file.nPoints, fps = file.fps, diag = file.header.diagonal;
const decoded = [];
for (let i = 0; i < F; i++) decoded.push(await file.frame(i));
// float32 positions (what the GPU gets), and float32 key times: within a millionth of the diagonal
const TOL = 1e-6 * diag;

/** The mesh's positions as getVertexPosition (the vertex shader's blend, on the CPU) gives them. */
function positions(mesh) {
  const v = new Vector3();
  const out = new Float64Array(3 * m);
  for (let k = 0; k < m; k++) {
    mesh.getVertexPosition(k, v);
    out[3 * k] = v.x; out[3 * k + 1] = v.y; out[3 * k + 2] = v.z;
  }
  return out;
}

function worst(a, b) {
  let d = 0;
  for (let k = 0; k < a.length; k++) d = Math.max(d, Math.abs(a[k] - b[k]));
  return d;
}

/** (1 - s) a + s b */
const mix = (a, b, s) => a.map((x, k) => (1 - s) * x + s * b[k]);

test('an AnimationMixer advancing through the clip shows each decoded frame at its time, the last included', async () => {
  const player = new VhmaPlayer(file);
  const { mesh, clip, animations } = await player.animation();
  assert.deepEqual(animations, [clip]);
  assert.ok(mesh.isMesh);
  assert.equal(clip.tracks.length, F);
  assert.ok(Math.abs(clip.duration - F / fps) < 1e-12);
  assert.equal(Object.keys(mesh.morphTargetDictionary).length, F);
  const mixer = new AnimationMixer(mesh);
  mixer.clipAction(clip).play();
  mixer.update(0);
  for (let i = 0; i < F; i++) {
    if (i > 0) mixer.update(1 / fps); // the mixer's own clock, a frame at a time
    assert.ok(worst(positions(mesh), decoded[i]) <= TOL, `frame ${i}: ${worst(positions(mesh), decoded[i]) / diag} of the diagonal`);
    const on = mesh.morphTargetInfluences.map((w, k) => [w, k]).filter(([w]) => w > 1e-5);
    assert.deepEqual(on.map(([, k]) => k), [i]);
  }
  // halfway through the loop's last step: the last frame blends into the first
  mixer.update(0.5 / fps);
  assert.ok(worst(positions(mesh), mix(decoded[F - 1], decoded[0], 0.5)) <= TOL);
  mixer.update(0.5 / fps); // wrapped around
  assert.ok(worst(positions(mesh), decoded[0]) <= TOL);
  // setTime anywhere, halfway between frames 6 and 7
  mixer.setTime(6.5 / fps);
  assert.ok(worst(positions(mesh), mix(decoded[6], decoded[7], 0.5)) <= TOL);
});

test('discrete interpolation holds each frame; a clip without the loop ends on the last frame', async () => {
  const player = new VhmaPlayer(file);
  const discrete = await player.animation({ interpolation: 'discrete' });
  const mixer = new AnimationMixer(discrete.mesh);
  mixer.clipAction(discrete.clip).play();
  mixer.setTime(6.7 / fps);
  assert.ok(worst(positions(discrete.mesh), decoded[6]) <= TOL);

  const once = await player.animation({ loop: false });
  assert.ok(Math.abs(once.clip.duration - (F - 1) / fps) < 1e-12);
  const mixer2 = new AnimationMixer(once.mesh);
  const action = mixer2.clipAction(once.clip);
  action.setLoop(LoopOnce, 1);
  action.clampWhenFinished = true;
  action.play();
  for (let k = 0; k < 3 * F; k++) mixer2.update(1 / fps); // well past the end
  assert.ok(worst(positions(once.mesh), decoded[F - 1]) <= TOL);
});

test('two actions cross-fading blend up to four frames, in the shader uniforms and the CPU positions', async () => {
  const player = new VhmaPlayer(file);
  const { mesh, clip, uniforms } = await player.animation();
  const mixer = new AnimationMixer(mesh);
  const a = mixer.clipAction(clip);
  const b = mixer.clipAction(clip.clone()); // the same clip, offset in time
  a.play();
  b.play();
  a.setEffectiveWeight(0.25);
  b.setEffectiveWeight(0.75);
  a.time = 2.5 / fps;
  b.time = 10.5 / fps;
  mixer.update(0);
  const on = mesh.morphTargetInfluences.filter((w) => w !== 0).length;
  assert.equal(on, MAX_BLEND);
  const expected = mix(mix(decoded[2], decoded[3], 0.5), mix(decoded[10], decoded[11], 0.5), 0.75);
  assert.ok(worst(positions(mesh), expected) <= TOL);
  // what the vertex shader gets: the four frames and their weights, the rest position's share 0
  mesh.onBeforeRender();
  const got = [...uniforms.vhmaIndex.value].map((i, k) => [i, uniforms.vhmaWeight.value.getComponent(k)]).sort((x, y) => x[0] - y[0]);
  const want = [[2, 0.125], [3, 0.125], [10, 0.375], [11, 0.375]];
  got.forEach(([i, w], k) => { assert.equal(i, want[k][0]); assert.ok(Math.abs(w - want[k][1]) < 1e-6); });
  assert.ok(Math.abs(uniforms.vhmaBase.value) < 1e-6);
});

test('the players draw the outward faces of closed surfaces, both faces of open ones', async () => {
  const player = new VhmaPlayer(file);
  assert.equal(player.side, 'front');
  assert.equal(player.object.material.side, FrontSide);
  assert.equal(new VhmaPlayer(file, { side: 'double' }).object.material.side, DoubleSide);
  // a tetrahedron, outward; the same inward; with a face missing
  const p = [0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1];
  const out = [0, 2, 1, 0, 1, 3, 0, 3, 2, 1, 2, 3];
  const inward = out.slice();
  for (let t = 0; t < inward.length; t += 3) [inward[t], inward[t + 1]] = [inward[t + 1], inward[t]];
  assert.equal(visibleSide(p, out), 'front');
  assert.equal(visibleSide(p, inward), 'back');
  assert.equal(visibleSide(p, out.slice(0, 9)), 'double');
  assert.equal(visibleSide(p, out.concat(out.slice(0, 3))), 'double'); // a face twice: not 2-manifold
  assert.equal({ front: FrontSide, back: BackSide }[visibleSide(p, inward)], BackSide);
});

test('VhmaLoader.parse gives a player whose animation an AnimationMixer plays', async () => {
  const player = await new VhmaLoader().setDracoDecoder(draco).parse(bytes);
  const { mesh, clip } = await player.animation();
  const mixer = new AnimationMixer(mesh);
  mixer.clipAction(clip).play();
  mixer.setTime((F - 1) / fps);
  assert.ok(worst(positions(mesh), decoded[F - 1]) <= TOL);
});

test('VhmaLoader.loadAnimation fetches a file and gives the mesh, the clip and the player', async () => {
  const server = createServer((req, res) => {
    if (req.url !== '/tube.vhma') { res.writeHead(404).end(); return; }
    res.writeHead(200, { 'Content-Length': bytes.length });
    // in two parts, as a network delivers it
    res.write(bytes.subarray(0, 500));
    setTimeout(() => res.end(bytes.subarray(500)), 20);
  });
  await new Promise((r) => server.listen(0, '127.0.0.1', r));
  try {
    const loader = new VhmaLoader().setDracoDecoder(draco);
    const { mesh, clip, animations, player } = await loader.loadAnimationAsync(`http://127.0.0.1:${server.address().port}/tube.vhma`);
    assert.ok(player instanceof VhmaPlayer);
    assert.deepEqual(animations, [clip]);
    const mixer = new AnimationMixer(mesh);
    mixer.clipAction(clip).play();
    mixer.setTime(7 / fps);
    assert.ok(worst(positions(mesh), decoded[7]) <= TOL);
    await assert.rejects(loader.loadAnimationAsync(`http://127.0.0.1:${server.address().port}/missing.vhma`), /HTTP 404/);
  } finally {
    server.close();
  }
});

test('every vector: the mixer at each frame time shows that decoded frame (meshes and point clouds)', async () => {
  const { readdirSync } = await import('node:fs');
  for (const name of readdirSync(dir).filter((f) => f.endsWith('.vhma'))) {
    const f = await openVhma(new Uint8Array(readFileSync(`${dir}${name}`)), { draco });
    const player = new VhmaPlayer(f);
    const { mesh, clip } = await player.animation();
    assert.equal(mesh.isPoints === true, !f.faces, name);
    const mixer = new AnimationMixer(mesh);
    mixer.clipAction(clip).play();
    const v = new Vector3();
    for (let i = 0; i < f.nFrames; i++) {
      mixer.setTime(i / f.fps);
      const want = await f.frame(i);
      let d = 0;
      for (let k = 0; k < f.nPoints; k++) {
        mesh.getVertexPosition(k, v);
        d = Math.max(d, Math.abs(v.x - want[3 * k]), Math.abs(v.y - want[3 * k + 1]), Math.abs(v.z - want[3 * k + 2]));
      }
      assert.ok(d <= 1e-6 * f.header.diagonal, `${name} frame ${i}: ${d / f.header.diagonal} of the diagonal`);
    }
  }
});
