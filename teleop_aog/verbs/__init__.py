"""One module per ``teleop`` verb (see ``teleop_aog/__init__.py`` for the contract)."""
