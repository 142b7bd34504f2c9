"""Reading rerun files back in tests: entities' columns, the blueprint's views, packed colours."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import rerun as rr


def read_rrd(path: Path, entities: set[str] | None = None) -> dict[str, dict[str, list]]:
    """``{entity: {column: [values of every row, all chunks]}}``, static and temporal, of every
    entity or of ``entities`` only; durations and timestamps as integer nanoseconds."""
    import pyarrow as pa

    out: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for chunk in rr.chunk.RrdReader(path).stream():
        if entities is not None and str(chunk.entity_path) not in entities:
            continue
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            column = batch.column(name)
            if pa.types.is_duration(column.type) or pa.types.is_timestamp(column.type):
                column = column.cast(pa.int64())
            if name != "rerun.controls.RowId":
                out[str(chunk.entity_path)][name].extend(column.to_pylist())
    return out


def read_blueprint(path: Path) -> dict[str, dict[str, list]]:
    """The layout the viewer opens the file with (the blueprint sent last), read back with
    rerun's reader: ``{blueprint entity: {component: value}}``."""
    import pyarrow as pa

    reader = rr.chunk.RrdReader(path)
    layouts = []
    for store in reader.blueprints():
        fields: dict[str, dict[str, list]] = defaultdict(dict)
        sent = 0
        for chunk in reader.stream(store=store):
            batch = chunk.to_record_batch()
            if "log_time" in batch.schema.names:
                sent = max(sent, max(batch.column("log_time").cast(pa.int64()).to_pylist()))
            for name in batch.schema.names:
                if ":" in name:
                    fields[str(chunk.entity_path)][name] = batch.column(name).to_pylist()[-1]
        layouts.append((sent, fields))
    return max(layouts, key=lambda layout: layout[0])[1]


def blueprint_views(path: Path) -> dict[str, dict]:
    """The views of the file's layout by display name: ``class``, ``origin``, ``contents`` and
    the eye (``position``, ``look_target``, ``eye_up``) of 3D views, ``bounds`` of graph views
    and which forces they enable; only views the root container reaches."""
    bp = read_blueprint(path)
    reachable, stack = set(), [f"container/{uuid_of(bp['/viewport']['ViewportBlueprint:root_container'])}"]
    while stack:
        item = stack.pop()
        reachable.add(item)
        stack += bp.get(f"/{item}", {}).get("ContainerBlueprint:contents", [])
    views = {}
    for entity, fields in bp.items():
        if "ViewBlueprint:class_identifier" not in fields or entity.lstrip("/") not in reachable:
            continue
        sub = {k: v for e, f in bp.items() if e.startswith(entity + "/") for k, v in f.items()}
        views[fields["ViewBlueprint:display_name"][0]] = {
            "class": fields["ViewBlueprint:class_identifier"][0], "origin": fields["ViewBlueprint:space_origin"][0],
            "contents": sub.get("ViewContents:query"), "position": (sub.get("EyeControls3D:position") or [None])[0],
            "look_target": (sub.get("EyeControls3D:look_target") or [None])[0],
            "eye_up": (sub.get("EyeControls3D:eye_up") or [None])[0],
            "bounds": (sub.get("VisualBounds2D:range") or [None])[0],
            "forces": {k.split(":")[0]: v[0] for k, v in sub.items() if k.endswith(":enabled") and k.startswith("Force")},
        }
    return views


def uuid_of(raw: list) -> str:
    import uuid

    return str(uuid.UUID(bytes=bytes(raw[0] if isinstance(raw[0], list) else raw)))


def rgba_u32(rgba) -> int:
    """A colour as rerun stores it: 0xRRGGBBAA."""
    return int.from_bytes(bytes(np.asarray(rgba, dtype=np.uint8)), "big")


def screenshots_module():
    """``docs/screenshots.py`` (the picture-making and picture-checking code of the docs) as a
    module, loaded once per process."""
    import importlib.util
    import sys

    name = "teleop_docs_screenshots"
    if name not in sys.modules:
        path = Path(__file__).resolve().parents[1] / "docs" / "screenshots.py"
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]
