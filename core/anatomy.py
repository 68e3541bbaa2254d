"""Joint cross-section ellipses and the bone ends located on them (thesis section 4.9).

The arm is modelled by one ellipse per joint (shoulder, elbow, wrist): the
cross-section of the limb in a plane through the joint.  The bone ends follow
FORMATS.md ("Bone ends"):

* humeral head (``humerus_proximal``) = shoulder ellipse centre (thesis Fig. 4.30);
* distal humerus = proximal ulna = the end of the elbow ellipse's minor axis on
  the posterior (olecranon) side, away from the bend (thesis Fig. 4.28, P2');
* proximal radius = elbow ellipse centre (thesis Fig. 4.28, P1');
* distal radius and distal ulna = the two foci of the wrist ellipse, the radius
  on the thumb side (thesis Fig. 4.29).

Two choices are not fixed by the geometry alone; the rules used here are
deterministic and documented so that ground truth and engine agree:

Olecranon side
    The bend direction is ``d = (S-E)/|S-E| + (W-E)/|W-E|`` (it points into
    the crook of the elbow, ``|d| = 2 cos(theta/2)`` for elbow angle theta).
    The olecranon is the minor-axis end ``E + b m`` with ``m . d < 0``.  When
    ``|m . d| < 2 cos(STRAIGHT_ARM_DEG / 2)`` (arm within 5 degrees of
    straight, or a bend along the major axis) the bend says nothing, and the
    *neutral-humeral-rotation prior* decides: the anatomical-position posterior
    direction ``(0, -1, 0)`` carried by the smallest rotation that takes the
    hanging humerus ``(0, 0, -1)`` onto the present humerus direction
    ``n = (E-S)/|E-S|`` (a humerus pointing straight up gets ``(0, +1, 0)``).
    The olecranon is the end with ``m . p > 0``.  This prior is mirror-
    symmetric, so it needs no side.  Either end lies at distance ``b`` from the
    centre, roughly perpendicular to the straight arm, so bone lengths differ
    by well under a millimetre between the two candidates there; only the 3D
    position of the point can jump (by ``2 b``) where the rule switches.
Thumb (radius) side
    With ``thumb_dir`` the radius is the focus ``F`` with
    ``(F - W) . thumb_dir > 0``.  Without it: the radius is the focus on the
    *flexor side* of the forearm, the side facing the upper arm, i.e. along
    ``g = (S-E) - ((S-E).a) a`` with forearm axis ``a = (W-E)/|W-E|``.  This
    holds for every forearm rotation strictly between full pronation and full
    supination: in neutral (wrist roll 0) the thumb points toward the
    shoulder side (thumb up with the elbow at the side; toward the chest in
    the thesis start pose, palm down), and it stays on that side through
    -90 < roll < 90 (FORMATS.md wrist roll).  At exactly +-90 (styloid line
    parallel to the epicondylar axis) the choice is ambiguous by nature.  For
    a straight arm (``|g| < sin(180 - STRAIGHT_ARM_DEG) |S-E|``) ``g`` is replaced by
    the anterior direction ``-p`` of the neutral-rotation prior above.
    Without a shoulder or elbow centre (and no ``thumb_dir``) the distal ends
    are NaN: the side cannot be told.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from limbscope.core.vec import finite
from limbscope.core.vec import norm as vnorm
from numpy.typing import NDArray

JOINTS: tuple[str, str, str] = ("shoulder", "elbow", "wrist")

BONE_END_NAMES: tuple[str, ...] = (
    "humerus_proximal",
    "humerus_distal",
    "radius_proximal",
    "radius_distal",
    "ulna_proximal",
    "ulna_distal",
)

BONES: tuple[str, str, str] = ("humerus", "radius", "ulna")

#: Elbow angle (degrees) above which the arm counts as straight for the
#: olecranon and thumb-side rules (the bend direction is then too short to trust).
STRAIGHT_ARM_DEG = 175.0

#: Tolerances for JointEllipse: |unit vector| may differ from 1 by this much
#: before normalisation (results files store 6 decimals), and |major . normal|
#: may be at most PERP_TOL (0.06 degrees from perpendicular).
UNIT_TOL = 1e-3
PERP_TOL = 1e-3

_NAN3 = np.full(3, np.nan)


def _vec3(value: object, name: str) -> NDArray[np.float64]:
    arr = np.array(value, dtype=np.float64).reshape(-1)
    if arr.shape != (3,):
        raise ValueError(f"JointEllipse.{name} must have shape (3,), got {np.shape(value)}.")
    if not finite(arr):
        raise ValueError(f"JointEllipse.{name} must be finite, got {arr.tolist()}.")
    return arr


def _unit(value: object, name: str) -> NDArray[np.float64]:
    arr = _vec3(value, name)
    norm = vnorm(arr)
    if abs(norm - 1.0) > UNIT_TOL:
        raise ValueError(f"JointEllipse.{name} must be a unit vector, got length {norm:.6g}.")
    return arr / norm


@dataclass(frozen=True)
class JointEllipse:
    """A joint cross-section ellipse in the lab frame (metres).

    Parameters
    ----------
    centre : (3,) array
        Ellipse centre.
    normal : (3,) array
        Unit normal of the cross-section plane (sign carries no meaning).
    major : (3,) array
        Unit major-axis direction, perpendicular to ``normal`` (sign carries no meaning).
    a, b : float
        Semi-major and semi-minor axes, ``a >= b > 0``.

    Raises
    ------
    ValueError
        Non-finite values, vectors not of unit length (within ``UNIT_TOL``),
        ``major`` not perpendicular to ``normal`` (within ``PERP_TOL``), or
        ``a < b`` / ``b <= 0``.  Stored vectors are renormalised and read-only.
    """

    centre: NDArray[np.float64]
    normal: NDArray[np.float64]
    major: NDArray[np.float64]
    a: float
    b: float

    def __post_init__(self) -> None:
        centre = _vec3(self.centre, "centre")
        normal = _unit(self.normal, "normal")
        major = _unit(self.major, "major")
        if abs(float(normal @ major)) > PERP_TOL:
            raise ValueError(
                "JointEllipse.major must be perpendicular to normal, "
                f"got cosine {normal @ major:.3g}."
            )
        a, b = float(self.a), float(self.b)
        if not (math.isfinite(a) and math.isfinite(b) and a >= b > 0.0):
            raise ValueError(f"JointEllipse axes must satisfy a >= b > 0, got a={a!r}, b={b!r}.")
        for name, arr in (("centre", centre), ("normal", normal), ("major", major)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)

    @property
    def minor(self) -> NDArray[np.float64]:
        """(3,) unit minor-axis direction, ``normal x major``."""
        m = np.cross(self.normal, self.major)
        return m / np.linalg.norm(m)

    @property
    def focal_distance(self) -> float:
        """Distance from centre to each focus, ``sqrt(a^2 - b^2)``."""
        return math.sqrt(max(self.a * self.a - self.b * self.b, 0.0))

    def foci(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The two foci ``centre +- c major`` (thesis Fig. 4.29)."""
        c = self.focal_distance * self.major
        return self.centre + c, self.centre - c

    def perimeter_points(self, count: int = 64) -> NDArray[np.float64]:
        """(count, 3) points on the ellipse perimeter, evenly spaced in parameter."""
        t = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)[:, None]
        return self.centre + self.a * np.cos(t) * self.major + self.b * np.sin(t) * self.minor


def _normalize(v: NDArray[np.float64]) -> NDArray[np.float64] | None:
    norm = float(np.linalg.norm(v))
    if not math.isfinite(norm) or norm < 1e-12:
        return None
    return v / norm


def neutral_posterior(humerus_dir: NDArray[np.float64]) -> NDArray[np.float64]:
    """Posterior direction of the elbow under neutral humeral rotation.

    The anatomical-position posterior ``(0, -1, 0)`` is carried by the smallest
    rotation taking the hanging humerus ``(0, 0, -1)`` onto ``humerus_dir``
    (Rodrigues' formula).  A humerus pointing straight up gets ``(0, 1, 0)``
    (shoulder flexed 180 degrees in the sagittal plane).

    Parameters
    ----------
    humerus_dir : (3,) array
        Unit direction from shoulder to elbow.

    Returns
    -------
    (3,) array
        Unit posterior direction, perpendicular to ``humerus_dir``.
    """
    down = np.array([0.0, 0.0, -1.0])
    post = np.array([0.0, -1.0, 0.0])
    n = humerus_dir
    c = float(down @ n)
    if c < -1.0 + 1e-9:
        return np.array([0.0, 1.0, 0.0])
    k = np.cross(down, n)
    # Rotation of v by the minimal rotation down -> n: v c + (k x v) + k (k.v) / (1 + c).
    p = post * c + np.cross(k, post) + k * float(k @ post) / (1.0 + c)
    p = p - float(p @ n) * n
    return p / np.linalg.norm(p)


def olecranon_point(
    elbow: JointEllipse, shoulder_centre: NDArray[np.float64], wrist_centre: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Distal humerus / proximal ulna: the minor-axis end away from the bend.

    Parameters
    ----------
    elbow : JointEllipse
    shoulder_centre, wrist_centre : (3,) array
        Joint centres ``S`` and ``W``; NaN where missing (one of them suffices).

    Returns
    -------
    (3,) array
        The point, NaN when neither ``S`` nor ``W`` is known.  Rule: module docstring.
    """
    e = elbow.centre
    m = elbow.minor
    s_dir = _normalize(shoulder_centre - e) if np.all(np.isfinite(shoulder_centre)) else None
    w_dir = _normalize(wrist_centre - e) if np.all(np.isfinite(wrist_centre)) else None
    if s_dir is None and w_dir is None:
        return _NAN3.copy()
    d = (s_dir if s_dir is not None else 0.0) + (w_dir if w_dir is not None else 0.0)
    dm = float(np.dot(d, m))
    if abs(dm) >= 2.0 * math.cos(math.radians(STRAIGHT_ARM_DEG) / 2.0):
        sign = -1.0 if dm > 0 else 1.0
    else:
        humerus = -s_dir if s_dir is not None else w_dir
        sign = 1.0 if float(neutral_posterior(humerus) @ m) >= 0 else -1.0
    return e + sign * elbow.b * m


def _flexor_side(
    s: NDArray[np.float64], e: NDArray[np.float64], axis: NDArray[np.float64]
) -> NDArray[np.float64] | None:
    """Direction from the forearm toward the upper arm, perpendicular to ``axis``."""
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(e))):
        return None
    se = s - e
    g = se - float(se @ axis) * axis
    length = float(np.linalg.norm(se))
    if length < 1e-12:
        return None
    if np.linalg.norm(g) >= math.sin(math.radians(180.0 - STRAIGHT_ARM_DEG)) * length:
        return g
    p = neutral_posterior(-se / length)
    return -(p - float(p @ axis) * axis)


def wrist_styloids(
    wrist: JointEllipse,
    shoulder_centre: NDArray[np.float64],
    elbow_centre: NDArray[np.float64],
    thumb_dir: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Distal radius and distal ulna: the wrist ellipse foci, radius on the thumb side.

    Parameters
    ----------
    wrist : JointEllipse
    shoulder_centre, elbow_centre : (3,) array
        NaN where missing.
    thumb_dir : (3,) array, optional
        Any direction pointing to the thumb side.

    Returns
    -------
    radius_distal, ulna_distal : (3,) arrays
        NaN when the side cannot be decided.  Rule: module docstring.
    """
    f1, f2 = wrist.foci()
    side = None
    if thumb_dir is not None:
        t = np.asarray(thumb_dir, dtype=np.float64).reshape(3)
        unit = _normalize(t) if np.all(np.isfinite(t)) else None
        if unit is not None and abs(float(unit @ wrist.major)) > 1e-9:
            side = unit
    if side is None:
        axis = None
        if np.all(np.isfinite(elbow_centre)):
            axis = _normalize(wrist.centre - elbow_centre)
        if axis is not None:
            side = _flexor_side(shoulder_centre, elbow_centre, axis)
        else:  # no elbow: the wrist plane normal stands in for the forearm axis
            side = _flexor_side(shoulder_centre, wrist.centre, wrist.normal)
    if side is None:
        return _NAN3.copy(), _NAN3.copy()
    if float((f1 - wrist.centre) @ side) >= 0:
        return f1, f2
    return f2, f1


def bone_ends(
    shoulder: JointEllipse | None,
    elbow: JointEllipse | None,
    wrist: JointEllipse | None,
    *,
    thumb_dir: NDArray[np.float64] | None = None,
) -> dict[str, NDArray[np.float64]]:
    """Locate the six bone ends on the joint ellipses (thesis section 4.9).

    Parameters
    ----------
    shoulder, elbow, wrist : JointEllipse or None
        None where the joint was not estimated.
    thumb_dir : (3,) array, optional
        A direction pointing to the thumb side at the wrist; without it the
        anatomical flexor-side rule of the module docstring is used.

    Returns
    -------
    dict of str to (3,) array
        Keyed by ``BONE_END_NAMES``; NaN triples where not estimable.

    Examples
    --------
    >>> ends = bone_ends(None, None, None)
    >>> bool(np.isnan(ends["radius_distal"]).all())
    True
    """
    s = shoulder.centre if shoulder is not None else _NAN3
    e = elbow.centre if elbow is not None else _NAN3
    w = wrist.centre if wrist is not None else _NAN3
    ends = {name: _NAN3.copy() for name in BONE_END_NAMES}
    ends["humerus_proximal"] = s.copy()
    if elbow is not None:
        ole = olecranon_point(elbow, s, w)
        ends["humerus_distal"] = ole
        ends["ulna_proximal"] = ole.copy()
        ends["radius_proximal"] = e.copy()
    if wrist is not None:
        rad, uln = wrist_styloids(wrist, s, e, thumb_dir)
        ends["radius_distal"] = rad
        ends["ulna_distal"] = uln
    return ends


def bone_lengths(ends: Mapping[str, NDArray[np.float64]]) -> dict[str, float]:
    """Euclidean bone lengths between the ends (FORMATS.md "Bone lengths").

    Parameters
    ----------
    ends : mapping of str to (3,) array
        As returned by :func:`bone_ends`.

    Returns
    -------
    dict of str to float
        ``humerus``, ``radius``, ``ulna`` in metres; NaN where an end is missing.
    """
    out = {}
    for bone in BONES:
        p = np.asarray(ends[f"{bone}_proximal"], dtype=np.float64)
        d = np.asarray(ends[f"{bone}_distal"], dtype=np.float64)
        out[bone] = float(np.linalg.norm(d - p))
    return out
