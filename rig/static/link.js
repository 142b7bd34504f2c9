// The page's WebSocket to teleop xr, on the page's own origin (docs/xr.md "Protocol").
// It answers pings at once (the clock estimate), hands status and geometry to listeners,
// sends frames unless the socket is backed up (those are counted as skipped and reported
// with the next frame sent), and reconnects by itself after a close.

const BACKED_UP_BYTES = 64 * 1024;
const RETRY_MIN_MS = 250;
const RETRY_MAX_MS = 4000;
const TAKEN_OVER = 4000;

export class Link {
  constructor(token, { onStatus, onGeometry, onState }) {
    this.token = token;
    this.onStatus = onStatus;
    this.onGeometry = onGeometry;
    this.onState = onState;
    this.socket = null;
    this.skipped = 0;
    this.retryMs = RETRY_MIN_MS;
    this.closedForGood = false;
  }

  get url() {
    const scheme = location.protocol === 'https:' ? 'wss:' : 'ws:';
    return `${scheme}//${location.host}/ws?token=${encodeURIComponent(this.token)}`;
  }

  get open() {
    return this.socket !== null && this.socket.readyState === WebSocket.OPEN;
  }

  connect() {
    this.onState('connecting');
    const socket = new WebSocket(this.url);
    this.socket = socket;
    socket.onopen = () => {
      this.retryMs = RETRY_MIN_MS;
      this.skipped = 0;
      this.onState('connected');
    };
    socket.onmessage = (event) => this.receive(event.data);
    socket.onclose = (event) => {
      if (this.socket !== socket) return;
      this.socket = null;
      if (event.code === TAKEN_OVER) {
        this.closedForGood = true;
        this.onState('another page took over');
        return;
      }
      this.onState('disconnected: reconnecting');
      setTimeout(() => this.connect(), this.retryMs);
      this.retryMs = Math.min(this.retryMs * 2, RETRY_MAX_MS);
    };
  }

  receive(text) {
    let message;
    try {
      message = JSON.parse(text);
    } catch {
      return;
    }
    if (message.type === 'ping') {
      this.send({ type: 'pong', id: message.id, t: performance.now() });
    } else if (message.type === 'status') {
      this.onStatus(message);
    } else if (message.type === 'geometry') {
      this.onGeometry(message.lines);
    }
  }

  send(message) {
    if (!this.open) return false;
    this.socket.send(JSON.stringify(message));
    return true;
  }

  // One XR frame: dropped (and counted) while the socket is backed up.
  sendFrame(frame) {
    if (!this.open) return;
    if (this.socket.bufferedAmount > BACKED_UP_BYTES) {
      this.skipped += 1;
      return;
    }
    frame.skipped = this.skipped;
    this.skipped = 0;
    this.socket.send(JSON.stringify(frame));
  }
}
