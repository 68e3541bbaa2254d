"""Forearm roll from the hand's breadth (default method, beyond the thesis).

The thesis measures wrist roll (eq. 5.13) from the major axis of the wrist
cross-section, the radial-ulnar styloid line.  That section is nearly round
(an adult wrist is about 1.5 : 1), and the silhouette tangents of three or
four views pin its orientation down weakly: one pixel of contour noise turns
the fitted axis by about 13 degrees (phantom, perfect 2D wrist points).

The hand just beyond the wrist turns with the distal radius: pronation and
supination happen between the radius and the ulna, not at the wrist, and
wrist flexion turns the hand about the styloid line itself.  Its section is
much flatter (palm breadth : thickness about 2.5 : 1), so the same
tangent-line fit (:func:`~limbscope.core.reconstruct.original_ellipse_multi`)
gives its breadth axis far better.  :func:`palm_axis` fits a few sections
across the palm, perpendicular to the forearm, and averages their major axes
with the wrist's own, each weighted by its flatness; :func:`with_palm_axis`
turns the wrist ellipse to that axis, keeping its centre, plane and
semi-axes.

Axes are lines, so they are averaged as doubled angles in the plane
perpendicular to the forearm.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from limbscope.core.anatomy import JointEllipse
from limbscope.core.camera import Rig
from limbscope.core.joints2d import ViewObservation, contour_points_at
from limbscope.core.reconstruct import original_ellipse_multi
from numpy.typing import NDArray

__all__ = ["PALM_SECTIONS", "palm_axis", "with_palm_axis"]

#: Where the palm sections are taken, in forearm lengths (elbow to wrist centre)
#: beyond the wrist centre.  An adult hand is about 0.7 forearm lengths long and
#: its fingers start at about 0.4 (anthropometric tables; a child's proportions
#: are close), so these sample the palm and stay short of the fingers.
PALM_SECTIONS = (0.15, 0.2, 0.25, 0.3, 0.35)
#: A palm section wider than this many wrist semi-major axes is not a hand
#: (the hand's silhouette merged with the torso or the other hand): an adult's
#: palm breadth is about 1.4 times the wrist's.
PALM_MAX_WIDTH_RATIO = 3.0
#: Views a section needs: five tangent lines take three views.
MIN_VIEWS = 3
#: How far a section's projected centre may lie from a view's medial line, in
#: pixels of a 640 x 480 view (scaled with the image diagonal): about half a
#: palm's breadth when the whole person is in view.
PALM_OFFSET_PX_REF = 40.0


def _unit(v: NDArray) -> NDArray:
    return v / np.linalg.norm(v)


def palm_axis(
    rig: Rig,
    observations: Mapping[str, ViewObservation],
    elbow: NDArray,
    wrist: JointEllipse,
    sections: Sequence[float] = PALM_SECTIONS,
) -> tuple[NDArray, int] | None:
    """The forearm's roll axis: palm sections' and the wrist's major axes, averaged.

    Parameters
    ----------
    rig : Rig
    observations : mapping of camera name to ViewObservation
        This frame set's views (their medial lines and contours).
    elbow : (3,) array
        Elbow centre; with the wrist centre it gives the forearm axis.
    wrist : JointEllipse
        The wrist's fitted cross-section.
    sections : sequence of float
        Section positions in forearm lengths beyond the wrist centre.

    Returns
    -------
    (axis, n) or None
        Unit axis perpendicular to the forearm, and the number of palm sections
        that entered it; None when no palm section could be fitted (the wrist's
        own axis then stands).
    """
    centre = np.asarray(wrist.centre, float)
    fore = centre - np.asarray(elbow, float)
    length = float(np.linalg.norm(fore))
    if not np.isfinite(length) or length <= 0:
        return None
    a = fore / length
    # an in-plane basis for the doubled-angle mean
    seed = np.eye(3)[int(np.argmin(np.abs(a)))]
    u = _unit(np.cross(a, seed))
    v = np.cross(a, u)

    def vote(axis: NDArray, e: JointEllipse) -> complex:
        theta = np.arctan2(axis @ v, axis @ u)
        return (1.0 - e.b / e.a) * np.exp(2j * theta)

    total = vote(wrist.major, wrist)
    used = 0
    for f in sections:
        p = centre + f * length * a
        cams, pts = [], []
        for name, obs in observations.items():
            if name not in rig:
                continue
            cam = rig[name]
            offset = PALM_OFFSET_PX_REF * math.hypot(*cam.image_size) / 800.0
            cp = contour_points_at(obs, cam.project(p[None, :])[0], offset)
            if cp is not None:
                cams.append(cam)
                pts.append(cp)
        if len(cams) < MIN_VIEWS:
            continue
        # only the section's axes and flatness vote: its centre's bias correction is skipped
        palm, _, _ = original_ellipse_multi(cams, pts, p, a, bias=False)
        if palm is None or palm.a > PALM_MAX_WIDTH_RATIO * wrist.a:
            continue
        total += vote(palm.major, palm)
        used += 1
    if used == 0 or abs(total) == 0:
        return None
    theta = 0.5 * np.angle(total)
    return np.cos(theta) * u + np.sin(theta) * v, used


def with_palm_axis(wrist: JointEllipse, axis: NDArray) -> JointEllipse:
    """The wrist ellipse turned in its own plane to ``axis`` (projected onto the plane).

    Centre, plane and semi-axes are kept.  An axis along the plane's normal
    (no direction in the plane) leaves the ellipse as it is.
    """
    n = wrist.normal
    m = np.asarray(axis, float) - (np.asarray(axis, float) @ n) * n
    norm = float(np.linalg.norm(m))
    if norm < 1e-6:
        return wrist
    return JointEllipse(wrist.centre, n, m / norm, wrist.a, wrist.b)
