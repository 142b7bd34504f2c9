"""The house's import order (docs/ARCHITECTURE.md): every package imports only the packages
below it, at module level and inside functions alike, so data flows one way.

``ALLOWED`` is the drawing in the docs as data: a package may import itself and what is listed
for it. A new arrow is a design change: make it in the docs and here together.
"""

from __future__ import annotations

import ast
from pathlib import Path

from helpers_repo import ROOT, tracked_files

FOLDERS = {"teleop_aog": "cli", "utils": "utils", "recorder": "recorder", "rig": "rig", "learner": "learner",
           "robot": "robot", "fixtures": "fixtures", "viewer": "viewer", "replay": "replay", "study": "study",
           "export": "export"}
BELOW = {
    "utils": set(),
    "recorder": {"utils"},
    "robot": {"utils"},
    "rig": {"recorder", "utils"},
    "learner": {"recorder", "utils"},
    "fixtures": {"recorder", "robot", "utils"},
    "viewer": {"learner", "recorder", "robot", "utils"},
    "replay": {"viewer", "learner", "recorder", "robot", "utils"},
    "study": {"replay", "viewer", "fixtures", "learner", "recorder", "robot", "utils"},
    "export": {"learner", "recorder", "utils"},
    "cli": {"export", "study", "replay", "viewer", "fixtures", "learner", "rig", "recorder", "robot", "utils"},
}


def _package_of(dotted: str) -> str | None:
    parts = dotted.split(".")
    if parts[0] != "teleop_aog" or len(parts) == 1 or parts[1] == "__version__":
        return None  # not ours, or the namespace root itself (the version), which every package has
    if parts[1] in ("cli", "verbs", "__main__"):
        return "cli"
    return parts[1] if parts[1] in BELOW else "cli"


def _imports(path: Path) -> list[tuple[int, str]]:
    """Every absolute teleop_aog module a file imports (``from teleop_aog import x`` names x)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "teleop_aog":
                found += [(node.lineno, f"teleop_aog.{alias.name}") for alias in node.names]
            else:
                found.append((node.lineno, node.module))
    return found


def test_the_layers_are_a_one_way_order():
    """``BELOW`` has no cycle: it is an order, so the drawing can be drawn floor by floor."""
    seen: set[str] = set()

    def visit(pkg: str, path: tuple[str, ...]) -> None:
        assert pkg not in path, f"cycle: {' -> '.join((*path, pkg))}"
        for lower in BELOW[pkg]:
            visit(lower, (*path, pkg))
        seen.add(pkg)

    for pkg in BELOW:
        visit(pkg, ())
    assert seen == set(BELOW)


def test_every_import_points_down():
    upward = []
    for name in tracked_files("*.py"):
        folder = name.split("/", 1)[0]
        if folder not in FOLDERS or (ROOT / name).is_file() is False:
            continue
        owner = FOLDERS[folder]
        for line, module in _imports(ROOT / name):
            target = _package_of(module)
            if target is None or target == owner:
                continue
            if target not in BELOW[owner]:
                upward.append(f"{name}:{line}: {owner} imports {module} ({target} is not below {owner})")
    assert not upward, "\n".join(upward)
