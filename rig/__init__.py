"""The rig: the live headset that publishes a demonstration into zenoh (``teleop xr``).

A WebXR page that a headset's own browser opens (``static/``: a few ES modules and a style
sheet, package data, nothing from a CDN), served with its WebSocket on one origin
(:mod:`.server`); the bridge that turns the page's frames into the rig's documented zenoh
streams (:mod:`.bridge`: poses in ``vr_world`` = WebXR ``local-floor``, ``ControllerInput``,
events, SceneInfo and tf, one ``seq`` per stream); the page's messages (:mod:`.protocol`);
the headset-to-host clock offset (:mod:`.clock`); the table calibration from three touched
corners (:mod:`.calibration`); the self-signed HTTPS certificate for Wi-Fi (:mod:`.tls`); a
camera beside the headset, published as JPEG ``foxglove.CompressedImage`` on the rig's clock
(:mod:`.camera`, ``teleop camera``).

docs/xr.md is the user's guide and the page protocol's reference. Imports recorder (the wire
format, sessions, delivery) and utils; records nothing itself.
"""
