// teleop xr's page: one button enters an immersive session (passthrough AR where the headset
// offers it, else VR) in the local-floor space; every XR frame goes to the bridge as one
// WebSocket message. In the style of immersive-web/webxr-samples: feature detection before the
// button is enabled, an explicit onXRFrame loop, no framework.

import { frameMessage, poseArray } from './frame.js';
import { Link } from './link.js';
import { Renderer } from './render.js';

const params = new URLSearchParams(location.search);
const token = params.get('token') ?? '';
const enterButton = document.getElementById('enter');
const field = (id) => document.getElementById(id);

let xrSession = null;
let xrRefSpace = null;
let gl = null;
let renderer = null;
let frameCount = 0;
let lastStatus = null;
let linkState = 'connecting';

let pendingLines = null;

const link = new Link(token, {
  onState: (state) => {
    linkState = state;
    field('link').textContent = state;
    field('link').className = state === 'connected' ? 'good' : 'bad';
    updatePanel();
  },
  onStatus: (status) => {
    lastStatus = status;
    showStatus(status);
    updatePanel();
  },
  onGeometry: (lines) => {
    pendingLines = lines;
  },
});

function clockText(s) {
  if (s.offset_ms === null) return 'syncing';
  return `synced +- ${s.uncertainty_ms.toFixed(2)} ms (offset ${(s.offset_ms / 1000).toFixed(4)} s)`;
}

function episodeText(s) {
  if (s.episode === null) return `ready for episode ${s.next_episode} (press A)`;
  return `${s.listening ? 'REC' : 'NO RECORDER'} episode ${s.episode}  ${s.elapsed_s.toFixed(1)} s`;
}

function countsText(c) {
  const parts = [`${c.published} frames`];
  for (const name of ['late', 'skipped', 'unsynced', 'bad', 'oversize']) if (c[name]) parts.push(`${c[name]} ${name}`);
  return parts.join(', ');
}

function showStatus(s) {
  field('rig').textContent = `rig ${s.rig}${s.listening ? ', a recorder is listening' : ', no recorder listening'}`;
  field('episode').textContent = episodeText(s);
  field('clock').textContent = clockText(s);
  field('table').textContent = s.calibration;
  field('counts').textContent = countsText(s.counts) + (s.bad_reason ? ` (last: ${s.bad_reason})` : '');
  field('notice').textContent = s.notice || '-';
}

function updatePanel() {
  if (!renderer) return;
  const s = lastStatus;
  const rows = [[`link: ${linkState}`, linkState === 'connected' ? '#7ee787' : '#ff7b72']];
  if (s) {
    rows.push([episodeText(s), s.episode !== null && s.listening ? '#ff7b72' : '#e8edf2']);
    rows.push([`table: ${s.calibration}`, s.calibrated ? '#e8edf2' : '#f2cc60']);
    rows.push([clockText(s), '#9fb0c0']);
    rows.push([countsText(s.counts), s.counts.bad + s.counts.oversize + s.counts.late ? '#f2cc60' : '#9fb0c0']);
    if (s.notice) rows.push([s.notice, '#f2cc60']);
  }
  renderer.setPanel(rows);
}

async function chooseMode() {
  if (!navigator.xr) return null;
  if (await navigator.xr.isSessionSupported('immersive-ar').catch(() => false)) return 'immersive-ar';
  if (await navigator.xr.isSessionSupported('immersive-vr').catch(() => false)) return 'immersive-vr';
  return null;
}

async function initXR() {
  link.connect();
  if (!token) field('support').textContent = 'This address has no token: open the URL that teleop xr printed.';
  if (!window.isSecureContext) {
    field('support').textContent = 'WebXR needs a secure origin: http://localhost (adb reverse) or https://.';
    return;
  }
  const mode = await chooseMode();
  if (mode === null) {
    field('support').textContent = 'This browser has no immersive WebXR session.';
    return;
  }
  enterButton.textContent = mode === 'immersive-ar' ? 'Enter VR (passthrough)' : 'Enter VR';
  enterButton.disabled = false;
  field('support').textContent = `WebXR ${mode} is available.`;
  enterButton.addEventListener('click', () => onRequestSession(mode));
}

async function onRequestSession(mode) {
  if (xrSession) {
    xrSession.end();
    return;
  }
  enterButton.disabled = true;
  try {
    const session = await navigator.xr.requestSession(mode, {
      requiredFeatures: ['local-floor'],
      optionalFeatures: ['hand-tracking'],
    });
    await onSessionStarted(session, mode);
  } catch (error) {
    field('support').textContent = `Could not start the session: ${error.message}`;
  } finally {
    enterButton.disabled = false;
  }
}

async function onSessionStarted(session, mode) {
  xrSession = session;
  enterButton.textContent = 'Exit VR';
  session.addEventListener('end', onSessionEnded);
  const canvas = field('xr-canvas');
  gl = canvas.getContext('webgl2', { xrCompatible: true, alpha: true });
  await gl.makeXRCompatible();
  session.updateRenderState({ baseLayer: new XRWebGLLayer(session, gl) });
  renderer = new Renderer(gl);
  updatePanel();
  // The streams' nominal rate is 90 Hz: ask for it where the headset can switch.
  const rates = session.supportedFrameRates ? Array.from(session.supportedFrameRates) : [];
  const wanted = Number(params.get('hz') ?? 90);
  if (rates.includes(wanted) && session.updateTargetFrameRate) session.updateTargetFrameRate(wanted).catch(() => {});
  xrRefSpace = await session.requestReferenceSpace('local-floor');
  xrRefSpace.addEventListener('reset', (event) => {
    link.send({ type: 'reset', transform: event.transform ? poseArray(event.transform) : null });
  });
  link.send({ type: 'session', state: 'started', mode });
  session.requestAnimationFrame(onXRFrame);
}

function onSessionEnded() {
  xrSession = null;
  renderer = null;
  enterButton.textContent = 'Enter VR';
  link.send({ type: 'session', state: 'ended' });
}

function onXRFrame(time, frame) {
  const session = frame.session;
  session.requestAnimationFrame(onXRFrame);
  frameCount += 1;
  link.sendFrame(frameMessage(frameCount, time, frame, xrRefSpace));

  if (pendingLines) {
    renderer.setLines(pendingLines);
    pendingLines = null;
  }
  const viewer = frame.getViewerPose(xrRefSpace);
  let leftGrip = null;
  for (const source of session.inputSources) {
    if (source.handedness === 'left' && source.gripSpace) {
      const pose = frame.getPose(source.gripSpace, xrRefSpace);
      if (pose) leftGrip = pose.transform;
    }
  }
  renderer.placePanel(leftGrip, viewer ? viewer.transform : null);
  const layer = session.renderState.baseLayer;
  gl.bindFramebuffer(gl.FRAMEBUFFER, layer.framebuffer);
  gl.clearColor(0, 0, 0, session.environmentBlendMode === 'opaque' ? 1 : 0);
  gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
  gl.enable(gl.DEPTH_TEST);
  if (!viewer) return;
  for (const view of viewer.views) {
    const viewport = layer.getViewport(view);
    gl.viewport(viewport.x, viewport.y, viewport.width, viewport.height);
    renderer.draw(view);
  }
}

initXR();
