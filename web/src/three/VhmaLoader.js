/**
 * three.js support: {@link VhmaLoader} (in the style of three.js loaders) loads a .vhma file, as it
 * streams in, into a {@link VhmaPlayer}: a `Mesh` (or `Points` for files without faces) whose
 * positions follow the decoded animation, with play / pause / seek; once every frame is decoded,
 * {@link VhmaPlayer#animation} (or {@link VhmaLoader#loadAnimation}) gives a morph-target mesh and an
 * `AnimationClip` for three.js's `AnimationMixer`. A level-ordered file (format 1.4) plays at the
 * finest decoding level that has arrived: every frame at the `harmonic` level once the bytes reach
 * the harmonic end, each frame replaced by its finer levels as they arrive.
 * @module three/VhmaLoader
 */
import {
  BackSide, BufferAttribute, BufferGeometry, DoubleSide, FrontSide, Loader, Mesh, MeshStandardMaterial, Points, PointsMaterial,
} from 'three';
import { LEVELS, openPartial, openVhma } from '../decoder.js';
import { createAnimation } from './animation.js';
import { loadDracoDecoderFrom } from '../browser/draco.js';
import { webBasisPool } from '../browser/pool.js';
import { loadZstdDecoder } from '../browser/zstd.js';
import { visibleSide } from './sides.js';
import { measure, now } from '../marks.js';

/**
 * @typedef {object} VhmaPlayerOptions
 * @property {import('three').Material} [material] the mesh's material (default: a MeshStandardMaterial
 *   drawing the faces `side` says)
 * @property {'auto'|'front'|'back'|'double'} [side] which faces the default material draws: `'auto'`
 *   (the default) draws only the outward faces of a closed, consistently oriented surface (a back
 *   face is then always hidden: half the triangles to rasterize) and both faces otherwise
 */

const rank = (level) => (level == null ? -1 : LEVELS.indexOf(level));

/**
 * Plays a decoded .vhma animation on a three.js object. Each frame is shown at the finest decoding
 * level its group has with the bytes here ({@link import('../decoder.js').VhmaFile#groupLevel}):
 * in a file in group order always `full`; in a level-ordered file (format 1.4) first `harmonic`,
 * then, as `RBAS` and the group's `FRES` chunk arrive, decoded again at `model` and `full`
 * ({@link VhmaPlayer#frameLevels}).
 */
export class VhmaPlayer {
  /**
   * @param {import('../decoder.js').VhmaFile} file
   * @param {VhmaPlayerOptions} [options]
   */
  constructor(file, options = {}) {
    this.file = file;
    const m = file.nPoints;
    const geometry = new BufferGeometry();
    const t = now();
    this.positions = new Float32Array(3 * m);
    this.positions.set(file.reference);
    geometry.setAttribute('position', new BufferAttribute(this.positions, 3));
    if (file.faces) {
      geometry.setIndex(new BufferAttribute(Uint32Array.from(file.faces), 1));
      geometry.computeVertexNormals();
      /** which faces can be seen: front, back or both (see {@link visibleSide}) */
      this.side = options.side && options.side !== 'auto' ? options.side : visibleSide(file.reference, file.faces, 0.001);
      const side = { front: FrontSide, back: BackSide, double: DoubleSide }[this.side];
      /** @type {Mesh|Points} */
      this.object = new Mesh(geometry, options.material ?? new MeshStandardMaterial({ color: 0xb0a090, roughness: 0.6, metalness: 0.05, side }));
    } else {
      this.object = new Points(geometry, options.material ?? new PointsMaterial({ color: 0x406080, size: 0.01 * file.header.diagonal }));
    }
    geometry.computeBoundingSphere();
    this.object.name = 'vhma';
    measure('player (geometry, normals, visible side)', t);
    /** decoded frames (float32, for display), by frame index */
    this.frames = new Array(file.nFrames);
    /** @type {import('../decoder.js').Level[]} the decoding level of each decoded frame */
    this.frameLevels = new Array(file.nFrames);
    /** their vertex normals (meshes only) and bounding spheres */
    this.normals = new Array(file.nFrames);
    this.spheres = new Array(file.nFrames);
    this.time = 0;
    this.playing = false;
    this.currentFrame = -1;
    this.decoded = 0;
    /** @type {((frame: number) => void)|null} called when a new frame is shown */
    this.onFrame = null;
    /** @type {((decoded: number, total: number) => void)|null} */
    this.onProgress = null;
    /** @type {((error: Error) => void)|null} */
    this.onError = null;
    this._decoding = null;
    /** @type {{resolve: () => void, reject: (e: Error) => void}[]} decodes waiting for groups */
    this._waiters = [];
    /** @type {Error|null} */
    this._failed = null;
    /** @type {Map<number, Promise<void>>} frames being decoded */
    this._pending = new Map();
  }

  get frameCount() { return this.file.nFrames; }
  get fps() { return this.file.fps; }
  get duration() { return this.file.nFrames / this.file.fps; }

  play() { this.playing = true; }
  pause() { this.playing = false; }

  /**
   * Show frame `i` (decoding it first if needed) and hold the clock there.
   * @param {number} i
   * @returns {Promise<void>}
   */
  async seek(i) {
    i = Math.min(Math.max(0, Math.floor(i)), this.frameCount - 1);
    this.time = i / this.fps;
    await this.ensure(i);
    this._show(i);
  }

  /**
   * Whether frame i is decoded at the finest level its group has now (and, with `final`, at the
   * finest it will ever have: `full`, or all a level prefix holds).
   * @param {number} i
   * @param {boolean} [final=false]
   */
  _upToDate(i, final = false) {
    if (!this.frames[i]) return false;
    const level = this.frameLevels[i];
    if (rank(level) < rank(this.file.groupLevel(Math.floor(i / this.file.framesPerGroup)))) return false;
    return !final || this._final(level);
  }

  /** @param {import('../decoder.js').Level|null} level whether no finer level of a group will come */
  _final(level) {
    return level === 'full' || (level !== null && (this.file.complete || this.file.prefix !== null));
  }

  /**
   * Decode frame i for display (a no-op when it is done), at the finest level its group has now
   * (waiting for the group's first chunk); with `final`, at the finest it will have (waiting for
   * the rest of a level-ordered file).
   * @param {number} i
   * @param {boolean} [final=false]
   * @returns {Promise<void>}
   */
  ensure(i, final = false) {
    if (this._upToDate(i, final)) return Promise.resolve();
    // one decode per frame, however many callers (the render loop asks every tick)
    const key = final ? -1 - i : i;
    let pending = this._pending.get(key);
    if (!pending) {
      pending = this._decodeFrame(i, final).finally(() => this._pending.delete(key));
      this._pending.set(key, pending);
    }
    return pending;
  }

  /**
   * @param {number} i
   * @param {boolean} final
   */
  async _decodeFrame(i, final) {
    const G = this.file.framesPerGroup;
    const g = Math.floor(i / G);
    let level;
    for (;;) {
      if (this._failed) throw this._failed;
      level = this.file.groupLevel(g);
      if (level !== null && (!final || this._final(level))) break;
      await new Promise((resolve, reject) => this._waiters.push({ resolve, reject }));
    }
    if (this.frames[i] && rank(this.frameLevels[i]) >= rank(level)) return;
    const f64 = await this.file.groupFrames(g, i - g * G, i - g * G + 1, { level });
    if (rank(this.frameLevels[i]) < rank(level)) {
      const first = !this.frames[i];
      const t = now();
      const positions = Float32Array.from(f64);
      if (this.file.faces) {
        // normals once per frame, when it is decoded, so that showing a frame is two copies
        const scratch = this._scratch ??= new BufferGeometry().setIndex(this.object.geometry.index);
        scratch.setAttribute('position', new BufferAttribute(positions, 3));
        scratch.computeVertexNormals();
        this.normals[i] = scratch.attributes.normal.array;
        scratch.deleteAttribute('normal');
      }
      const sphere = new BufferGeometry().setAttribute('position', new BufferAttribute(positions, 3));
      sphere.computeBoundingSphere();
      this.spheres[i] = sphere.boundingSphere;
      this.frames[i] = positions;
      this.frameLevels[i] = level;
      measure(`frame ${i} for display (float32, normals)`, t);
      if (first) {
        this.decoded++;
        this.onProgress?.(this.decoded, this.frameCount);
      } else if (i === this.currentFrame) {
        this.currentFrame = -1; // a finer level of the frame on screen: the next update shows it
      }
    }
  }

  /** Groups arrived: let waiting decodes go on. */
  _arrived() {
    for (const w of this._waiters.splice(0)) w.resolve();
  }

  /**
   * The rest of the file will not come (it failed a check, or the transfer did).
   * @param {Error} error
   */
  _fail(error) {
    this._failed = error;
    for (const w of this._waiters.splice(0)) w.reject(error);
    this.pause();
    this.onError?.(error);
  }

  /**
   * Decode every frame in the background, group by group as they arrive, each at the finest level
   * it will have (a level-ordered file: once its residuals have arrived).
   * @returns {Promise<void>}
   */
  decodeAll() {
    this._decoding ??= (async () => {
      try {
        for (let i = 0; i < this.frameCount; i++) {
          await this.ensure(i, true);
          await new Promise((r) => setTimeout(r, 0)); // let the page draw between frames
        }
      } catch (e) {
        this.onError?.(e);
        throw e;
      }
    })();
    return this._decoding;
  }

  /**
   * Advance the clock by `dt` seconds when playing and show the frame due (call once per render).
   * @param {number} dt
   * @returns {boolean} whether a different frame is now shown
   */
  update(dt) {
    if (this.playing) this.time = (this.time + dt) % this.duration;
    const i = Math.min(this.frameCount - 1, Math.floor(this.time * this.fps + 1e-9));
    const stale = !this._upToDate(i);
    if (stale) this.ensure(i).catch((e) => this.onError?.(e)); // (a finer level has arrived: decoded meanwhile)
    if (i === this.currentFrame || !this.frames[i]) return false;
    this._show(i);
    return true;
  }

  /** @param {number} i */
  _show(i) {
    this.positions.set(this.frames[i]);
    const geometry = this.object.geometry;
    geometry.attributes.position.needsUpdate = true;
    if (this.file.faces) {
      geometry.attributes.normal.array.set(this.normals[i]);
      geometry.attributes.normal.needsUpdate = true;
    }
    geometry.boundingSphere = this.spheres[i];
    this.currentFrame = i;
    this.onFrame?.(i);
  }

  /**
   * The whole animation for three.js's animation system, once every frame is decoded: a new `Mesh`
   * (or `Points`) holding each decoded frame as a morph target (float32 positions and 16-bit
   * octahedral vertex normals, in a texture the vertex shader reads), and an `AnimationClip` of one
   * `NumberKeyframeTrack` per frame on `.morphTargetInfluences[frameI]` (influence 1 at the
   * frame's time, 0 at its neighbours', as `AnimationClip.CreateFromMorphTargetSequence`), which a
   * standard `AnimationMixer` plays: at time `i / fps` the mesh shows decoded frame `i`; between two
   * frames, their linear blend (`interpolation: 'discrete'`: the earlier frame). Nothing is uploaded
   * per displayed frame but four frame indices and weights (see {@link module:three/animation}).
   * The frames take `nFrames x nPoints x 16` bytes of GPU memory.
   * @param {import('./animation.js').AnimationOptions} [options]
   * @returns {Promise<ReturnType<typeof createAnimation>>}
   */
  async animation(options = {}) {
    await this.decodeAll();
    return createAnimation({ frames: this.frames, normals: this.normals, fps: this.fps, object: this.object }, options);
  }

  /** Free the GPU resources. */
  dispose() {
    this.file.dispose();
    this.object.geometry.dispose();
    this.object.material.dispose();
  }
}

/** Loads .vhma files into {@link VhmaPlayer}s. */
export class VhmaLoader extends Loader {
  /** @param {import('three').LoadingManager} [manager] */
  constructor(manager) {
    super(manager);
    this.dracoPath = '';
    this.draco = null;
    this.workerUrl = null;
    /** inflate zstd frames with three.js's zstddec (WebAssembly) instead of fzstd */
    this.zstd = true;
    this.workers = 0;
    this._pool = null;
    /** @type {VhmaPlayerOptions} */
    this.playerOptions = {};
  }

  /**
   * Options of the players this loader makes.
   * @param {VhmaPlayerOptions} options
   */
  setPlayerOptions(options) { this.playerOptions = options; return this; }

  /**
   * Folder (URL, ending in '/') holding three.js's draco_wasm_wrapper.js and draco_decoder.wasm.
   * @param {string} path
   */
  setDracoDecoderPath(path) { this.dracoPath = path; return this; }

  /** @param {any} module a Draco decoder module to use as it is */
  setDracoDecoder(module) { this.draco = module; return this; }

  /**
   * Evaluate the basis in Web Workers running the bundled basis worker script: they start at once
   * (loading their script while the file is fetched), evaluate the basis as soon as the file's cage
   * and reference have arrived, while the page's thread decodes the rest, keep it, and multiply the
   * frames (see `basisPool` in {@link import('../decoder.js').OpenOptions}).
   * @param {string|URL} url
   * @param {number} [count] default: navigator.hardwareConcurrency
   */
  setBasisWorker(url, count) {
    this.workerUrl = url;
    this.workers = count;
    this._pool?.terminate();
    this._pool = null;
    this._startWorkers();
    return this;
  }

  _startWorkers() {
    if (this.workerUrl && !this._pool && typeof Worker !== 'undefined') {
      const cores = (globalThis.navigator && navigator.hardwareConcurrency) || 2;
      this._pool = webBasisPool(this.workerUrl, this.workers || cores);
    }
  }

  async _options() {
    const options = {};
    this._startWorkers();
    if (this._pool) options.basisPool = this._pool;
    // (the Draco module and the WebAssembly zstd decoder are compiled while the file is fetched)
    const zstd = this.zstd ? loadZstdDecoder().catch(() => {}) : null; // (without it: fzstd)
    options.draco = this.draco ?? (this.dracoPath ? await loadDracoDecoderFrom(this.dracoPath) : null);
    await zstd;
    return options;
  }

  /**
   * Load `url`, streaming: `onLoad(player)` is called as soon as the file's header chunks have
   * arrived; its frame groups become playable as they arrive.
   * @param {string} url
   * @param {(player: VhmaPlayer) => void} onLoad
   * @param {(event: {loaded: number, total: number}) => void} [onProgress]
   * @param {(error: Error) => void} [onError]
   */
  load(url, onLoad, onProgress, onError) {
    const fail = (e) => {
      if (onError) onError(e);
      else console.error(e);
      this.manager.itemError(url);
    };
    this.manager.itemStart(url);
    this._stream(this.manager.resolveURL((this.path || '') + url), onLoad, onProgress)
      .then(() => this.manager.itemEnd(url), fail);
  }

  /**
   * Load `url` for three.js's animation system: `onLoad({ mesh, clip, animations, player })` once
   * every frame has arrived and is decoded, `mesh` and `clip` as {@link VhmaPlayer#animation} makes
   * them (`new AnimationMixer(mesh).clipAction(clip).play()`); `player` is the streaming player
   * (play / pause / seek on its own mesh, `player.object`).
   * @param {string} url
   * @param {(result: Awaited<ReturnType<VhmaPlayer['animation']>> & {player: VhmaPlayer}) => void} onLoad
   * @param {(event: {loaded: number, total: number}) => void} [onProgress]
   * @param {(error: Error) => void} [onError]
   * @param {import('./animation.js').AnimationOptions} [options]
   */
  loadAnimation(url, onLoad, onProgress, onError, options) {
    const fail = (e) => {
      if (onError) onError(e);
      else console.error(e);
      this.manager.itemError(url);
    };
    this.manager.itemStart(url);
    // (_stream settles once the whole file has arrived)
    this._stream(this.manager.resolveURL((this.path || '') + url), () => {}, onProgress)
      .then(async (player) => onLoad({ ...(await player.animation(options)), player }))
      .then(() => this.manager.itemEnd(url), fail);
  }

  /**
   * {@link VhmaLoader#loadAnimation} as a promise.
   * @param {string} url
   * @param {(event: {loaded: number, total: number}) => void} [onProgress]
   * @param {import('./animation.js').AnimationOptions} [options]
   * @returns {Promise<Awaited<ReturnType<VhmaPlayer['animation']>> & {player: VhmaPlayer}>}
   */
  loadAnimationAsync(url, onProgress, options) {
    return new Promise((resolve, reject) => this.loadAnimation(url, resolve, onProgress, reject, options));
  }

  /**
   * @param {string} url
   * @param {(player: VhmaPlayer) => void} onLoad
   * @param {(event: {loaded: number, total: number}) => void} [onProgress]
   */
  async _stream(url, onLoad, onProgress) {
    let player = null;
    try {
      return await this._read(url, onLoad, onProgress, (p) => { player = p; });
    } catch (e) {
      player?._fail(e);
      throw e;
    }
  }

  /**
   * @param {string} url
   * @param {(player: VhmaPlayer) => void} onLoad
   * @param {((event: {loaded: number, total: number}) => void)|undefined} onProgress
   * @param {(player: VhmaPlayer) => void} created
   */
  async _read(url, onLoad, onProgress, created) {
    const options = this._options();
    const response = await fetch(url, { headers: this.requestHeader, credentials: this.withCredentials ? 'include' : 'same-origin' });
    if (!response.ok) throw new Error(`${url}: HTTP ${response.status}`);
    const total = Number(response.headers.get('Content-Length')) || 0;
    let bytes = new Uint8Array(total || 1 << 16);
    let loaded = 0;
    let player = null;
    const reader = response.body.getReader();
    for (;;) {
      const { done, value } = await reader.read();
      if (done) break;
      if (loaded + value.length > bytes.length) {
        const grown = new Uint8Array(Math.max(2 * bytes.length, loaded + value.length));
        grown.set(bytes.subarray(0, loaded));
        bytes = grown;
      }
      bytes.set(value, loaded);
      loaded += value.length;
      onProgress?.({ loaded, total });
      if (loaded < 16) continue;
      const view = bytes.subarray(0, loaded);
      if (!player) {
        const opts = await options;
        const t = now();
        const file = await openPartial(view, opts);
        if (file) measure('open (header chunks)', t);
        if (file) {
          player = new VhmaPlayer(file, this.playerOptions);
          created(player);
          onLoad(player);
        }
      } else {
        player.file.extend(view);
        player._arrived();
      }
    }
    const all = bytes.subarray(0, loaded);
    if (!player) {
      player = new VhmaPlayer(await openVhma(all, await options), this.playerOptions);
      onLoad(player);
    } else {
      player.file.finish(all);
      player._arrived();
    }
    return player;
  }

  /**
   * A player for a whole file's bytes.
   * @param {ArrayBuffer|Uint8Array} data
   * @returns {Promise<VhmaPlayer>}
   */
  async parse(data) {
    const bytes = data instanceof Uint8Array ? data : new Uint8Array(data);
    return new VhmaPlayer(await openVhma(bytes, await this._options()), this.playerOptions);
  }

  /** Stop the basis workers. */
  dispose() {
    this._pool?.terminate();
    this._pool = null;
  }
}

