// worker_threads entry: evaluates rows of the basis matrix (see pool.js).
import { parentPort } from 'node:worker_threads';
import * as basis from './basis.js';
import { serveBasis } from './pool.js';

parentPort.on('message', (msg) => serveBasis(msg, (reply, transfer) => parentPort.postMessage(reply, transfer), basis));
