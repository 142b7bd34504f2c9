// Injected by tests/test_xr_browser.py before the page loads (DevTools
// Page.addScriptToEvaluateOnNewDocument), right after iwer's UMD build: Meta's Immersive Web
// Emulation Runtime takes the place of a headset, a Quest 3 with Touch Plus controllers.
// The product's page knows nothing of it; the test moves and presses through `__emulator`.
(() => {
  if (window !== window.top) return;
  const device = new IWER.XRDevice(IWER.metaQuest3);
  device.installRuntime({ forceInstall: true });
  const emulator = {
    device,
    frames: 0,
    // Head or a controller to a pose (local-floor metres, quaternion scalar last).
    pose(part, p, q) {
      const target = part === 'head' ? device : device.controllers[part];
      target.position.set(p[0], p[1], p[2]);
      if (q) target.quaternion.set(q[0], q[1], q[2], q[3]);
    },
    // A button's value from the next frame on: 'trigger', 'squeeze', 'thumbstick', 'a-button', ...
    press(hand, button, value) {
      device.controllers[hand].updateButtonValue(button, value);
    },
    gripOffset(hand) {
      return Array.from(IWER.metaQuest3.controllerConfig.layout[hand].gripOffsetMatrix);
    },
  };
  const count = () => {
    emulator.frames += 1;
    requestAnimationFrame(count);
  };
  requestAnimationFrame(count);
  window.__emulator = emulator;
})();
