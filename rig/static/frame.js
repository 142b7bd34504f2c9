// One XR frame as the bridge's `frame` message (docs/xr.md "Protocol"): the viewer pose and
// each input source, all in the local-floor reference space (the bridge's vr_world).

// Metres and quaternions to 1e-6: far below tracking noise, and shorter JSON.
const round6 = (v) => Math.round(v * 1e6) / 1e6;

export function poseArray(transform) {
  const p = transform.position;
  const q = transform.orientation;
  return [p.x, p.y, p.z, q.x, q.y, q.z, q.w].map(round6);
}

function spacePose(frame, space, refSpace) {
  const pose = space ? frame.getPose(space, refSpace) : null;
  return pose ? poseArray(pose.transform) : null;
}

function jointPose(frame, hand, name, refSpace) {
  const joint = hand.get(name);
  const pose = joint ? frame.getJointPose(joint, refSpace) : null;
  return pose ? pose.transform : null;
}

// WebXR Hand Input: the wrist's pose, and the thumb-to-index distance for the pinch.
function handSource(frame, source, refSpace) {
  const wrist = jointPose(frame, source.hand, 'wrist', refSpace);
  const thumb = jointPose(frame, source.hand, 'thumb-tip', refSpace);
  const index = jointPose(frame, source.hand, 'index-finger-tip', refSpace);
  const message = { kind: 'hand', wrist: wrist ? poseArray(wrist) : null, aim: spacePose(frame, source.targetRaySpace, refSpace) };
  if (thumb && index) {
    const a = thumb.position;
    const b = index.position;
    message.pinch = round6(Math.hypot(a.x - b.x, a.y - b.y, a.z - b.z));
  }
  return message;
}

// A controller: grip and target-ray poses, its xr-standard gamepad's buttons and axes.
function controllerSource(frame, source, refSpace) {
  const gamepad = source.gamepad;
  const clamp = (v, lo, hi) => Math.min(hi, Math.max(lo, v));
  return {
    kind: 'controller',
    grip: spacePose(frame, source.gripSpace, refSpace),
    aim: spacePose(frame, source.targetRaySpace, refSpace),
    buttons: gamepad ? Array.from(gamepad.buttons, (b) => round6(clamp(b.value, 0, 1))) : [],
    axes: gamepad ? Array.from(gamepad.axes, (a) => round6(clamp(a, -1, 1))) : [],
  };
}

export function frameMessage(n, time, frame, refSpace) {
  const viewer = frame.getViewerPose(refSpace);
  const message = {
    type: 'frame',
    n,
    t: frame.predictedDisplayTime ?? time,
    head: viewer ? poseArray(viewer.transform) : null,
  };
  for (const source of frame.session.inputSources) {
    if (source.handedness !== 'left' && source.handedness !== 'right') continue;
    message[source.handedness] = source.hand
      ? handSource(frame, source, refSpace)
      : controllerSource(frame, source, refSpace);
  }
  return message;
}
