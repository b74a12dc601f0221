// VhmaPlayer (three.js) in Node: frames follow the clock, seek, and groups awaited as they arrive.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import { openPartial, openVhma, CorruptDataError } from '../src/index.js';
import { loadDracoDecoder } from '../src/node.js';
import { VhmaPlayer } from '../src/three/VhmaLoader.js';

const dir = fileURLToPath(new URL('../../format_spec/vectors/', import.meta.url));
const draco = await loadDracoDecoder();
const bytes = new Uint8Array(readFileSync(`${dir}tube-low-rank-bcc.vhma`)); // three groups, faces in CONN

test('the player shows the frame its clock asks for, with the decoded positions', async () => {
  const file = await openVhma(bytes, { draco });
  const player = new VhmaPlayer(file);
  assert.ok(player.object.isMesh);
  await player.decodeAll();
  const shown = [];
  player.onFrame = (i) => shown.push(i);
  await player.seek(2);
  assert.equal(player.currentFrame, 2);
  const expected = await file.frame(2);
  player.positions.forEach((v, k) => assert.ok(Math.abs(v - expected[k]) <= 1e-6 * file.header.diagonal));
  player.play();
  player.update(1 / file.fps); // one frame later
  assert.equal(player.currentFrame, 3);
  player.pause();
  player.update(10);
  assert.equal(player.currentFrame, 3);
  player.play();
  player.update(player.duration); // wraps around to the same frame
  assert.equal(player.currentFrame, 3);
  assert.deepEqual(shown, [2, 3]);
  assert.ok(player.object.geometry.boundingSphere.radius > 0);
});

test('a frame of a group that has not arrived waits for it; a failed transfer rejects the wait', async () => {
  const cut = bytes.length - 40; // inside the last group
  const file = await openPartial(bytes.subarray(0, cut), { draco });
  assert.ok(file.groupsAvailable < file.nGroups);
  const player = new VhmaPlayer(file);
  const last = file.nFrames - 1;
  let done = false;
  const waiting = player.ensure(last).then(() => { done = true; });
  await new Promise((r) => setTimeout(r, 20));
  assert.equal(done, false);
  file.finish(bytes);
  player._arrived();
  await waiting;
  assert.ok(player.frames[last]);

  const other = new VhmaPlayer(await openPartial(bytes.subarray(0, cut), { draco }));
  const wait = other.ensure(last);
  other._fail(new CorruptDataError('the transfer broke'));
  await assert.rejects(wait, CorruptDataError);
});

test('a frame asked for many times is decoded once', async () => {
  const file = await openVhma(bytes, { draco });
  const player = new VhmaPlayer(file);
  let calls = 0;
  const groupFrames = file.groupFrames.bind(file);
  file.groupFrames = (...args) => { calls++; return groupFrames(...args); };
  await Promise.all([player.ensure(0), player.ensure(0), player.seek(0), player.ensure(0)]);
  for (let k = 0; k < 5; k++) player.update(0);
  await player.ensure(0);
  assert.equal(calls, 1);
});
