// Web Worker entry: evaluates rows of the basis matrix (see pool.js).
import * as basis from './basis.js';
import { serveBasis } from './pool.js';

self.onmessage = (e) => serveBasis(e.data, (reply, transfer) => self.postMessage(reply, transfer), basis);
