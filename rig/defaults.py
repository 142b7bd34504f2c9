"""The rig's defaults that ``teleop xr --help`` shows, in a module that imports nothing: the
verb's parser reads them here so that ``--help`` loads neither numpy nor the bridge
(``rig.server`` uses the same names)."""

#: The headset page's port.
DEFAULT_PORT = 8443
