"""Recording path: the wire format (``messages``: keys and the one typed decoder; ``schemas``:
the JSON Schemas), zenoh sessions and delivery (``session``, ``delivery``, ``certs``), streaming
a recording, the MCAP recorder, reading, finding and recovering files; the record format of a
replay's robot data (``robot_format``), which replay writes and export reads.

Imports utils only; knows nothing of the rig, the learner, the robot or replay.
"""
