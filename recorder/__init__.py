"""Recording path: the wire format (``messages``: keys and the one typed decoder; ``schemas``:
the JSON Schemas), zenoh sessions and delivery (``bridge``, ``delivery``, ``certs``), streaming
a recording, the MCAP recorder, reading, finding and recovering files.

Knows nothing of the learner, the robot or replay.
"""
