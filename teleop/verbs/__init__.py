"""One module per ``teleop`` verb (see ``teleop/__init__.py`` for the contract)."""
