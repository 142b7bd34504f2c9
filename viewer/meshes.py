"""Baxter's geometry in a form rerun reads: COLLADA meshes converted once to GLB, and a URDF.

The example-robot-data description ships its visual meshes as COLLADA (``.DAE``), which rerun
does not read. :func:`rerun_urdf` converts each mesh the URDF uses to binary glTF (GLB) with
trimesh (+ pycollada), writes a copy of the URDF whose ``package://`` mesh paths point at the
GLB files and whose ``<collision>`` elements are dropped (rerun would draw them over the
visuals), and caches both under the user cache directory, keyed by the description's package
version and this converter's version. Later calls return the cached URDF at once.

Each mesh is flattened (scene-graph transforms applied), coloured per vertex by its
sub-meshes' authored material colours (the description has no textures, only colours;
channels floored at :data:`MIN_CHANNEL`), and its duplicated vertices merged, which shrinks
e.g. the pedestal from 155k to ~41k vertices. The URDF's flat ``<material>`` of a mesh visual
is dropped (rerun would multiply it into those colours, darkening everything); primitive
visuals keep theirs.
The description is located by :func:`robot.baxter.description_dir` (the same files pybullet
loads). The COLLADA ``up_axis`` is ignored, as pybullet and trimesh do: the geometry is already +z up
in link coordinates (the torso is ~0.94 m tall along z).
"""

from __future__ import annotations

import importlib.metadata
import shutil
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

from teleop_aog.utils.cache import cache_root
from teleop_aog.viewer.errors import ViewerError

#: Bump when the conversion changes, so stale caches are rebuilt.
CONVERTER_VERSION = 2
#: Darkest channel value written (0-255): the authored near-black (4, 4, 4) parts would be
#: invisible against rerun's dark background; 40 keeps them dark grey.
MIN_CHANNEL = 40

_DISTRIBUTION = "example-robot-data"
_PACKAGE_PREFIX = "package://example-robot-data/robots/baxter_description/"


def baxter_description_dir() -> Path:
    """The installed ``baxter_description`` directory: :func:`robot.baxter.description_dir`
    (``$TELEOP_ROBOT_DESCRIPTION`` overrides it; a missing package raises RobotError)."""
    from teleop_aog.robot.baxter import description_dir

    return description_dir()


def rerun_urdf(cache_dir: Path | None = None) -> Path:
    """Path of a Baxter URDF whose visual meshes rerun can read, converting them on first use.

    Parameters
    ----------
    cache_dir
        Where to keep the converted description; default ``cache_root() / "rerun"``.

    Returns
    -------
    Path
        ``<cache>/baxter-<package version>-c<converter version>/baxter.urdf``.
    """
    version = importlib.metadata.version(_DISTRIBUTION)
    target = (cache_dir or cache_root() / "rerun") / f"baxter-{version}-c{CONVERTER_VERSION}"
    urdf = target / "baxter.urdf"
    if urdf.is_file():
        return urdf
    _build(baxter_description_dir(), target)
    return urdf


def _build(description: Path, target: Path) -> None:
    """Convert into a temporary sibling directory, then rename: concurrent builders never see
    a half-written cache, and the loser of a race simply discards its copy."""
    target.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=target.name + ".", dir=target.parent))
    try:
        source = (description / "urdf" / "baxter.urdf").read_text()
        text, meshes = rewrite_urdf(source, target)
        for rel in meshes:
            convert_mesh(description / rel, work / _glb_name(rel))
        (work / "baxter.urdf").write_text(text)
        try:
            work.rename(target)
        except OSError:  # another process finished first
            if not (target / "baxter.urdf").is_file():
                raise
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _glb_name(rel: str) -> str:
    return str(Path(rel).with_suffix(".glb"))


def convert_mesh(src: Path, dst: Path) -> int:
    """Convert one COLLADA (or any trimesh-readable) mesh to GLB with per-vertex colours.

    Returns
    -------
    int
        Number of vertices written.
    """
    import numpy as np
    import trimesh

    try:
        scene = trimesh.load(src, force="scene")
    except Exception as exc:  # trimesh/pycollada raise many types
        raise ViewerError(f"{src}: cannot read mesh ({exc})") from exc
    parts = []
    for geom in scene.dump():
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        color = np.maximum(np.asarray(_main_color(geom), dtype=np.uint8), MIN_CHANNEL)
        part = trimesh.Trimesh(vertices=geom.vertices, faces=geom.faces, process=True)
        part.visual = trimesh.visual.ColorVisuals(part, vertex_colors=np.tile(color, (len(part.vertices), 1)))
        parts.append(part)
    if not parts:
        raise ViewerError(f"{src}: mesh has no triangles")
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(trimesh.Scene(parts).export(file_type="glb"))
    return sum(len(p.vertices) for p in parts)


def _main_color(geom) -> tuple[int, int, int, int]:
    """The material's base colour (RGBA, 0-255), or mid grey if it has none."""
    visual = geom.visual
    material = getattr(visual, "material", None)
    if material is not None:
        return tuple(int(c) for c in material.main_color)
    if visual.kind is not None:
        return tuple(int(c) for c in visual.main_color)
    return (128, 128, 128, 255)


def rewrite_urdf(text: str, mesh_dir: Path) -> tuple[str, list[str]]:
    """The URDF with mesh paths pointing at ``mesh_dir``'s GLB files, no ``<collision>`` and no
    ``<material>`` on mesh visuals.

    Parameters
    ----------
    text
        URDF XML with ``package://example-robot-data/robots/baxter_description/...`` meshes.
    mesh_dir
        Directory that will hold the converted meshes (same relative layout, ``.glb``).

    Returns
    -------
    tuple[str, list[str]]
        The new URDF text, and the package-relative paths of the meshes it still uses.
    """
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ViewerError(f"baxter.urdf: not valid XML ({exc})") from exc
    for link in root.iter("link"):
        for collision in link.findall("collision"):
            link.remove(collision)
        for visual in link.findall("visual"):
            material = visual.find("material")
            if visual.find("geometry/mesh") is not None and material is not None:
                visual.remove(material)
    used = set()
    for mesh in root.iter("mesh"):
        name = mesh.get("filename", "")
        if name.startswith(_PACKAGE_PREFIX):
            rel = name[len(_PACKAGE_PREFIX) :]
            used.add(rel)
            mesh.set("filename", str(mesh_dir / _glb_name(rel)))
    return ET.tostring(root, encoding="unicode"), sorted(used)
