"""Garment definitions: the physical truth of every garment, as pure data.

Nothing here imports pybullet: the synthetic demonstrator (``fixtures/``) reads these
definitions to build its virtual garment (the same garment a few per cent off in size, one
asset per replication, folded as a cloth simulated at the scene's physics fidelity), the
learner sees them only through the recording's SceneInfo, and ``robot/`` meshes them into
soft bodies.

Frame ``garment`` (docs/design.md): origin at the garment's centre on the table, +x along its
width, +y from hem (or cuffs) to collar (or waist). "Left" means -x: the left of the garment
as drawn, seen from above with the collar away from the viewer. Units are metres.

Keypoints carry a *role* from one vocabulary shared by all garments (:data:`ROLES`), so that
an action learned on one garment ("fold the left side in", role ``left_side``) finds its
counterpart on another (the t-shirt's sleeve is the trousers' leg). A role names a place,
not a garment part, and each role appears at most once per garment so the mapping is
unambiguous.

Each garment also lists its :class:`Fold` operations in the order a person would do them:
which keypoints are grasped and the line the grasped part is folded over. The landing point
of a grasped keypoint is its mirror image about that line (:meth:`Fold.landing`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from teleop_aog.robot.errors import RobotError

Point = tuple[float, float]

#: The shared role vocabulary, one place on a flat garment each.
ROLES = (
    "left_side",  # the outer part of the left half (sleeve, leg, side edge)
    "right_side",
    "bottom_left",  # the hem / cuff corners
    "bottom_right",
    "top_left",  # shoulders / waist corners
    "top_right",
    "top",  # collar / neckline / waist centre
    "middle_left",  # inside the body, left of centre: the "fold in half" grasp
    "middle_right",
)


@dataclass(frozen=True)
class Fold:
    """One fold: grasp ``grasp`` keypoints and lay them over the line ``line``.

    ``line`` is two points of the fold line in the garment frame; the part of the garment on
    the grasped keypoints' side of it is the part that moves.
    """

    grasp: tuple[str, ...]
    line: tuple[Point, Point]

    @property
    def label(self) -> str:
        """The action label docs/design.md gives this fold: grasped keypoints, sorted, joined by +."""
        return "+".join(sorted(self.grasp))

    def landing(self, point: Point) -> Point:
        """Mirror ``point`` about the fold line: where a grasped point is laid down."""
        (x0, y0), (x1, y1) = self.line
        dx, dy = x1 - x0, y1 - y0
        norm2 = dx * dx + dy * dy
        t = ((point[0] - x0) * dx + (point[1] - y0) * dy) / norm2
        fx, fy = x0 + t * dx, y0 + t * dy
        return (2.0 * fx - point[0], 2.0 * fy - point[1])

    def side(self, point: Point) -> float:
        """Signed side of ``point`` relative to the line (same sign = same side)."""
        (x0, y0), (x1, y1) = self.line
        return (x1 - x0) * (point[1] - y0) - (y1 - y0) * (point[0] - x0)


@dataclass(frozen=True)
class Garment:
    """A flat garment: its outline, named keypoints with roles, and its folds.

    Parameters
    ----------
    name : str
        Garment type, e.g. ``"t-shirt"``.
    outline : tuple of (x, y)
        The flat garment's boundary polygon in the garment frame, counter-clockwise, metres.
    keypoints : dict
        ``{name: (x, y)}`` in the garment frame, metres. Names become action labels.
    roles : dict
        ``{keypoint name: role}``, roles from :data:`ROLES`, each used at most once.
    folds : tuple of Fold
        The garment's folds in the usual order (the scripted fold runs them all).
    """

    name: str
    outline: tuple[Point, ...]
    keypoints: dict[str, Point]
    roles: dict[str, str]
    folds: tuple[Fold, ...]
    thickness: float = field(default=0.003)

    def __post_init__(self) -> None:
        unknown = set(self.roles.values()) - set(ROLES)
        if unknown:
            raise ValueError(f"{self.name}: roles not in the shared vocabulary: {sorted(unknown)}")
        if len(set(self.roles.values())) != len(self.roles):
            raise ValueError(f"{self.name}: a role is used twice")
        if set(self.roles) != set(self.keypoints):
            raise ValueError(f"{self.name}: every keypoint needs exactly one role")
        for fold in self.folds:
            missing = set(fold.grasp) - set(self.keypoints)
            if missing:
                raise ValueError(f"{self.name}: fold grasps unknown keypoints {sorted(missing)}")

    @property
    def size(self) -> tuple[float, float]:
        """``(width, length)`` in metres: the outline's extent along x and y."""
        xs = [p[0] for p in self.outline]
        ys = [p[1] for p in self.outline]
        return (max(xs) - min(xs), max(ys) - min(ys))

    def keypoint_for_role(self, role: str) -> str | None:
        """The keypoint that plays ``role`` on this garment, or None if it has none."""
        for name, r in self.roles.items():
            if r == role:
                return name
        return None

    def fold_for(self, label: str) -> Fold | None:
        """The fold whose action label is ``label``, or None."""
        for fold in self.folds:
            if fold.label == label:
                return fold
        return None

    def area(self) -> float:
        """Area of the flat outline (shoelace formula), m^2."""
        pts = self.outline
        s = 0.0
        for (x0, y0), (x1, y1) in zip(pts, pts[1:] + pts[:1]):
            s += x0 * y1 - x1 * y0
        return abs(s) / 2.0


def _symmetric(right_half: list[Point]) -> tuple[Point, ...]:
    """A left-right symmetric CCW outline from its right half, listed bottom to top.

    A last point on the axis (x = 0) is shared by both halves and kept once.
    """
    left = [(-x, y) for x, y in reversed(right_half) if x != 0.0]
    return tuple(right_half + left)


# T-shirt, the training garment: body 0.40 x 0.50, short sleeves to 0.64 overall width.
TSHIRT = Garment(
    name="t-shirt",
    outline=_symmetric(
        [
            (0.20, -0.25),  # right hem corner
            (0.20, 0.08),  # right armpit
            (0.32, 0.11),  # sleeve cuff, lower
            (0.30, 0.22),  # sleeve cuff, upper
            (0.16, 0.25),  # right shoulder
            (0.07, 0.25),  # neckline
            (0.0, 0.21),  # collar front
        ]
    ),
    keypoints={
        "left_sleeve": (-0.30, 0.165),
        "right_sleeve": (0.30, 0.165),
        "left_hem": (-0.19, -0.24),
        "right_hem": (0.19, -0.24),
        "left_shoulder": (-0.16, 0.24),
        "right_shoulder": (0.16, 0.24),
        "collar": (0.0, 0.21),
        "left_chest": (-0.09, 0.12),
        "right_chest": (0.09, 0.12),
    },
    roles={
        "left_sleeve": "left_side",
        "right_sleeve": "right_side",
        "left_hem": "bottom_left",
        "right_hem": "bottom_right",
        "left_shoulder": "top_left",
        "right_shoulder": "top_right",
        "collar": "top",
        "left_chest": "middle_left",
        "right_chest": "middle_right",
    },
    folds=(
        Fold(("left_sleeve",), ((-0.10, -1.0), (-0.10, 1.0))),
        Fold(("right_sleeve",), ((0.10, -1.0), (0.10, 1.0))),
        Fold(("left_hem", "right_hem"), ((-1.0, 0.0), (1.0, 0.0))),
        Fold(("left_chest",), ((0.0, -1.0), (0.0, 1.0))),
    ),
)

# Towel: a plain rectangle, folded in half bottom to top.
TOWEL = Garment(
    name="towel",
    outline=((-0.25, -0.20), (0.25, -0.20), (0.25, 0.20), (-0.25, 0.20)),
    keypoints={
        "bottom_left": (-0.24, -0.19),
        "bottom_right": (0.24, -0.19),
        "top_left": (-0.24, 0.19),
        "top_right": (0.24, 0.19),
        "left_edge": (-0.24, 0.0),
        "right_edge": (0.24, 0.0),
    },
    roles={
        "bottom_left": "bottom_left",
        "bottom_right": "bottom_right",
        "top_left": "top_left",
        "top_right": "top_right",
        "left_edge": "left_side",
        "right_edge": "right_side",
    },
    folds=(Fold(("bottom_left", "bottom_right"), ((-1.0, 0.0), (1.0, 0.0))),),
)

# Trousers laid flat, waist at +y: legs fold in at the sides, then cuffs up to the waist.
TROUSERS = Garment(
    name="trousers",
    outline=(
        (-0.20, -0.27),  # left cuff, outer
        (-0.03, -0.27),  # left cuff, inner
        (0.0, 0.05),  # crotch
        (0.03, -0.27),
        (0.20, -0.27),
        (0.18, 0.27),  # right waist
        (-0.18, 0.27),
    ),
    keypoints={
        "left_leg": (-0.185, 0.0),
        "right_leg": (0.185, 0.0),
        "left_cuff": (-0.12, -0.26),
        "right_cuff": (0.12, -0.26),
        "left_waist": (-0.17, 0.26),
        "right_waist": (0.17, 0.26),
        "waist": (0.0, 0.26),
    },
    roles={
        "left_leg": "left_side",
        "right_leg": "right_side",
        "left_cuff": "bottom_left",
        "right_cuff": "bottom_right",
        "left_waist": "top_left",
        "right_waist": "top_right",
        "waist": "top",
    },
    folds=(
        Fold(("left_leg",), ((-0.09, -1.0), (-0.09, 1.0))),
        Fold(("right_leg",), ((0.09, -1.0), (0.09, 1.0))),
        Fold(("left_cuff", "right_cuff"), ((-1.0, 0.0), (1.0, 0.0))),
    ),
)

# Shorts: short wide legs.
SHORTS = Garment(
    name="shorts",
    outline=(
        (-0.21, -0.15),
        (-0.03, -0.15),
        (0.0, -0.02),
        (0.03, -0.15),
        (0.21, -0.15),
        (0.18, 0.15),
        (-0.18, 0.15),
    ),
    keypoints={
        "left_leg": (-0.195, -0.03),
        "right_leg": (0.195, -0.03),
        "left_cuff": (-0.12, -0.14),
        "right_cuff": (0.12, -0.14),
        "left_waist": (-0.17, 0.14),
        "right_waist": (0.17, 0.14),
    },
    roles={
        "left_leg": "left_side",
        "right_leg": "right_side",
        "left_cuff": "bottom_left",
        "right_cuff": "bottom_right",
        "left_waist": "top_left",
        "right_waist": "top_right",
    },
    folds=(
        Fold(("left_leg",), ((-0.08, -1.0), (-0.08, 1.0))),
        Fold(("right_leg",), ((0.08, -1.0), (0.08, 1.0))),
        Fold(("left_cuff", "right_cuff"), ((-1.0, 0.0), (1.0, 0.0))),
    ),
)

# Dress: narrow bodice with straps, flared skirt.
DRESS = Garment(
    name="dress",
    outline=_symmetric(
        [
            (0.25, -0.27),  # right hem corner
            (0.13, 0.05),  # waist
            (0.15, 0.20),  # armhole
            (0.12, 0.27),  # strap
            (0.06, 0.27),
            (0.0, 0.20),  # neckline
        ]
    ),
    keypoints={
        "left_skirt": (-0.18, -0.10),
        "right_skirt": (0.18, -0.10),
        "left_hem": (-0.23, -0.26),
        "right_hem": (0.23, -0.26),
        "left_strap": (-0.09, 0.26),
        "right_strap": (0.09, 0.26),
        "neckline": (0.0, 0.20),
    },
    roles={
        "left_skirt": "left_side",
        "right_skirt": "right_side",
        "left_hem": "bottom_left",
        "right_hem": "bottom_right",
        "left_strap": "top_left",
        "right_strap": "top_right",
        "neckline": "top",
    },
    folds=(
        Fold(("left_skirt",), ((-0.10, -1.0), (-0.10, 1.0))),
        Fold(("right_skirt",), ((0.10, -1.0), (0.10, 1.0))),
        Fold(("left_hem", "right_hem"), ((-1.0, 0.0), (1.0, 0.0))),
    ),
)

GARMENTS: dict[str, Garment] = {g.name: g for g in (TSHIRT, TOWEL, TROUSERS, SHORTS, DRESS)}


def garment(name: str) -> Garment:
    """The garment called ``name``.

    Raises
    ------
    RobotError
        ``unknown garment 'sock'; expected one of dress, shorts, ...`` when there is none.
    """
    try:
        return GARMENTS[name]
    except KeyError:
        raise RobotError(f"unknown garment {name!r}; expected one of {', '.join(sorted(GARMENTS))}") from None


def scaled(g: Garment, factor: float) -> Garment:
    """``g`` uniformly scaled about its centre by ``factor`` (a physical garment of another
    size: the study perturbs sizes between trials). The name stays the same."""
    if not factor > 0:
        raise ValueError(f"scaled: factor must be positive, got {factor}")

    def s(p: Point) -> Point:
        return (p[0] * factor, p[1] * factor)

    return Garment(
        name=g.name,
        outline=tuple(s(p) for p in g.outline),
        keypoints={k: s(p) for k, p in g.keypoints.items()},
        roles=dict(g.roles),
        folds=tuple(Fold(f.grasp, (s(f.line[0]), s(f.line[1]))) for f in g.folds),
        thickness=g.thickness,
    )
