"""Helpers every package may import, at the bottom of the house: stopping a long-running verb
(:mod:`.stopping`), owning a child process (:mod:`.child_process`), free ports (:mod:`.ports`),
the cache directory (:mod:`.cache`), worker pools (:mod:`.pool`), pacing output at a rate
against the wall clock (:mod:`.pacing`), debouncing a grip or trigger into closed or open
(:mod:`.hysteresis`), which points lie inside a polygon (:mod:`.geometry`), and JPEG encoding
(:mod:`.jpeg`).

Imports nothing of the project.
"""
