"""Helpers every package may import, at the bottom of the house: stopping a long-running verb
(:mod:`.stopping`), owning a child process (:mod:`.child_process`), free ports (:mod:`.ports`),
the cache directory (:mod:`.cache`), worker pools (:mod:`.pool`).

Imports nothing of the project.
"""
