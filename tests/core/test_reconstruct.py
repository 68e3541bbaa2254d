"""3D stage (core.reconstruct, thesis 4.8) against exact synthetic silhouettes.

The scene: a 4-camera rig around an arm (shoulder, elbow, wrist 0.30 m and
0.26 m apart, elbow bent) whose joint cross-sections are known 3D ellipses in
the planes of thesis eq. 4.8.  Two exact models give each view's two contour
points analytically:

* ``cylinder``: the limb is locally an elliptical cylinder along the plane
  normal.  A view's silhouette touches the cylinder along the generators
  through the points of the cross-section where the cylinder's tangent plane
  contains the camera centre, i.e. the tangent points of the ellipse from the
  camera centre projected on the plane.  The contour points are the images of
  those points, optionally moved along the generator by ``axial`` metres
  (the 2D stage does not know where along the limb the section lies).
* ``disc``: the cross-section alone.  The reference view's points are as for
  the cylinder; each other view's points are the frontier points with the
  reference view (where the ellipse's tangent lies in a plane through the
  baseline): the thesis' perspective-ellipse construction is exact there.
"""

from __future__ import annotations

import numpy as np
import pytest
from limbscope.core.anatomy import JOINTS, JointEllipse
from limbscope.core.camera import Camera, Rig, epipolar_lines, fundamental_matrix
from limbscope.core.ellipse import ellipse_from_conic, fit_perspective_ellipse
from limbscope.core.reconstruct import (
    cross_section_normals,
    diameter_gate,
    joint_centres,
    original_ellipse_multi,
    original_ellipse_thesis,
    reconstruct_joints,
    silhouette_points,
)

# ------------------------------------------------------------------- scene
SIZES = {"shoulder": (0.060, 0.048), "elbow": (0.045, 0.034), "wrist": (0.032, 0.021)}


def look_at(centre, target):
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return R, -R @ centre


def make_rig(n: int = 4, distortion: bool = True) -> Rig:
    """n cameras 2.6-3.0 m from the arm over a half circle in front, 640x480, f = 800 px.

    No two cameras face each other: opposite views see a cylinder's section
    along the same tangent directions and add no constraint on its shape.
    """
    target = np.array([0.25, 0.30, 1.30])
    cams = []
    for i in range(n):
        az = np.deg2rad(-80 + 180 * i / max(n - 1, 1) + 5 * (i % 2))
        r = 2.6 + 0.2 * (i % 3)
        c = target + np.array([r * np.cos(az), r * np.sin(az), 0.4 - 0.25 * i])
        R, t = look_at(c, target)
        f = 800.0 + 10 * i
        K = np.array([[f, 0, 320 + 3 * i], [0, f, 240 - 2 * i], [0, 0, 1]])
        dist = np.array([-0.12, 0.03, 5e-4, -3e-4, 0.0]) if distortion else np.zeros(5)
        cams.append(Camera(f"cam{i}", (640, 480), K, dist, R, t))
    return Rig(tuple(cams), "cam0")


def make_arm(roll_deg: float = 0.0) -> dict[str, JointEllipse]:
    """True joint ellipses: planes by thesis eq. 4.8 on the true centres."""
    S = np.array([0.20, 0.20, 1.40])
    E = S + 0.30 * np.array([0.15, 0.95, -0.27]) / np.linalg.norm([0.15, 0.95, -0.27])
    W = E + 0.26 * np.array([-0.55, 0.55, 0.63]) / np.linalg.norm([-0.55, 0.55, 0.63])
    centres = {"shoulder": S, "elbow": E, "wrist": W}
    normals = cross_section_normals(centres)
    out = {}
    for k, j in enumerate(JOINTS):
        n = normals[j]
        e1 = np.cross([0.0, 0.0, 1.0], n)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        ang = np.deg2rad(20 + 50 * k + roll_deg)
        out[j] = JointEllipse(centres[j], n, np.cos(ang) * e1 + np.sin(ang) * e2, *SIZES[j])
    return out


def _axes(e: JointEllipse):
    return e.major, np.cross(e.normal, e.major)


def tangent_points(e: JointEllipse, apex: np.ndarray) -> np.ndarray:
    """(2, 3) points of ``e`` whose tangents pass through ``apex`` projected onto its plane."""
    u, v = _axes(e)
    o = np.array([(apex - e.centre) @ u / e.a, (apex - e.centre) @ v / e.b])
    R = np.linalg.norm(o)
    assert R > 1, "apex inside the cylinder"
    t = np.arctan2(o[1], o[0]) + np.array([1, -1]) * np.arccos(1 / R)
    return e.centre + np.outer(e.a * np.cos(t), u) + np.outer(e.b * np.sin(t), v)


def contour_points(rig: Rig, arm: dict[str, JointEllipse], model: str = "cylinder",
                   axial: float = 0.0, noise_px: float = 0.0, seed: int = 0,
                   ref: str | None = None):
    """Exact (or noisy) contour points per joint and camera, in distorted pixels.

    ``ref`` is the view whose frontier points the ``disc`` model uses
    (default: the rig's reference camera).
    """
    rng = np.random.default_rng(seed)
    ref = rig.reference_camera if ref is None else rig[ref]
    pts: dict[str, dict[str, np.ndarray | None]] = {}
    for j, e in arm.items():
        pts[j] = {}
        for cam in rig:
            if model == "disc" and cam is not ref:
                base = cam.centre - ref.centre  # frontier points: tangents from baseline ∩ plane
                lam = ((e.centre - ref.centre) @ e.normal) / (base @ e.normal)
                Q = tangent_points(e, ref.centre + lam * base)
            else:
                Q = tangent_points(e, cam.centre)
            shifts = axial * np.array([1.0, -0.6])[:, None] * e.normal
            x = cam.project(Q + shifts)
            pts[j][cam.name] = x + rng.normal(scale=noise_px, size=x.shape) if noise_px else x
    return pts


def errors(est: JointEllipse, true: JointEllipse) -> dict[str, float]:
    """Centre (m), axes (m), normal and major-axis angles (degrees, axes are lines)."""
    cosn = min(1.0, abs(float(est.normal @ true.normal)))
    m = est.major - (est.major @ true.normal) * true.normal
    cosm = min(1.0, abs(float(m @ true.major)) / np.linalg.norm(m))
    return {"centre": float(np.linalg.norm(est.centre - true.centre)),
            "a": abs(est.a - true.a), "b": abs(est.b - true.b),
            "normal_deg": float(np.degrees(np.arccos(cosn))),
            "major_deg": float(np.degrees(np.arccos(cosm)))}


# ------------------------------------------------------------------- tests
def test_scene_is_consistent():
    """The generated contour points really are silhouette points: rays tangent to the cylinder."""
    rig, arm = make_rig(), make_arm()
    pts = contour_points(rig, arm)
    for j, e in arm.items():
        u, v = _axes(e)
        for cam in rig:
            o, d = cam.rays(pts[j][cam.name])
            for di in d:  # the ray's closest approach to the axis, in ellipse units, is 1
                s = np.linspace(0, 5, 200001)
                p = o + s[:, None] * di - e.centre
                q = (p @ u / e.a) ** 2 + (p @ v / e.b) ** 2
                assert abs(q.min() - 1.0) < 1e-6


@pytest.mark.parametrize("method, model", [("multi", "cylinder"), ("thesis", "disc")])
def test_exact_recovery(method, model):
    """Noise-free contour points of each method's exact model, full pipeline.

    The limits are the brief's (1 mm, 1 degree).  The eq. 4.7 midpoint centre
    is biased along the limb (a view's two silhouette points are not
    symmetric under perspective: the chord of contact of a circle of radius r
    seen from distance D lies r^2/D towards the camera, ~1 mm for a 6 cm
    shoulder at 1.5-3 m).  "multi" predicts and removes that bias from the
    fitted cylinder, so it is exact (measured ~1e-9 m); "thesis" keeps it
    (measured 0.1-0.4 mm) and its axes are exact to ~0.02 mm.
    """
    rig, arm = make_rig(), make_arm()
    res = reconstruct_joints(rig, contour_points(rig, arm, model), method=method)
    for j in JOINTS:
        assert res.reasons[j] == "", res.reasons[j]
        est, true = res.ellipses[j], arm[j]
        err = errors(est, true)
        assert err["centre"] < 1e-3 and err["a"] < 1e-3 and err["b"] < 1e-3, (j, err)
        assert err["normal_deg"] < 1.0 and err["major_deg"] < 1.0, (j, err)
        if method == "multi":
            assert err["centre"] < 1e-6, (j, err)
            assert err["a"] < 1e-6 and err["b"] < 1e-6 and err["major_deg"] < 0.01, (j, err)


@pytest.mark.parametrize("method, model", [("multi", "cylinder"), ("thesis", "disc")])
def test_original_ellipse_exact_given_the_plane(method, model):
    """With the true plane both constructions are exact to round-off.

    "multi" takes the plane through the eq. 4.7 centre (it removes that
    centre's predicted bias along the normal); "thesis" the true plane.
    """
    rig, arm = make_rig(), make_arm()
    pts = contour_points(rig, arm, model)
    X, _, _ = joint_centres(rig, pts)
    ref, others = rig["cam0"], [c for c in rig if c.name != "cam0"]
    for i, (j, e) in enumerate(arm.items()):
        if method == "multi":
            est, why, _ = original_ellipse_multi(list(rig), [pts[j][c.name] for c in rig],
                                                 X[i], e.normal)
        else:
            est, why = original_ellipse_thesis(ref, others, pts[j]["cam0"],
                                               [pts[j][c.name] for c in others], e.centre, e.normal)
        assert why == ""
        err = errors(est, e)
        assert err["centre"] < 1e-8 and err["a"] < 1e-8 and err["b"] < 1e-8, (j, err)
        assert err["major_deg"] < 1e-5, (j, err)


def test_perspective_ellipse_is_the_projected_section():
    """The PE fitted from P0, P0' and the epipolar lines equals the image of the 3D section.

    The image of the section is the conic ``H^-T C H^-1`` of the plane-to-image
    homography ``H = K [e1 e2 c]`` (camera frame); in the disc model the
    epipolar lines are exactly tangent to it.
    """
    rig, arm = make_rig(), make_arm()
    pts = contour_points(rig, arm, "disc")
    ref = rig["cam0"]
    for j, e in arm.items():
        u, v = e.major, np.cross(e.normal, e.major)
        H = ref.K @ np.column_stack([ref.R @ u, ref.R @ v, ref.R @ e.centre + ref.t])
        C_plane = np.diag([1 / e.a**2, 1 / e.b**2, -1.0])
        Hi = np.linalg.inv(H)
        true = ellipse_from_conic(Hi.T @ C_plane @ Hi)
        lines = np.vstack([epipolar_lines(fundamental_matrix(c, ref),
                                          c.undistort_pixels(pts[j][c.name]))
                           for c in rig if c is not ref])
        fit = fit_perspective_ellipse(ref.undistort_pixels(pts[j]["cam0"]), lines)
        assert fit.ellipse is not None, fit.reason
        np.testing.assert_allclose(fit.ellipse.centre, true.centre, atol=1e-6)
        np.testing.assert_allclose([fit.ellipse.a, fit.ellipse.b], [true.a, true.b], atol=1e-6)
        assert abs(np.sin(fit.ellipse.phi - true.phi)) < 1e-6
        assert fit.rms < 1e-6


def test_multi_is_invariant_to_axial_position_of_contour_points():
    """Contour points anywhere along the cylinder's generators give the same section.

    Given the plane, every silhouette ray is used only through its tangent
    plane, so the in-plane ellipse is exact even with each contour point up
    to 3 cm along the limb from the section.
    """
    rig, arm = make_rig(), make_arm()
    rng = np.random.default_rng(3)
    for j, e in arm.items():
        cams, pts = [], []
        for cam in rig:
            Q = tangent_points(e, cam.centre)
            cams.append(cam)
            pts.append(cam.project(Q + rng.uniform(-0.03, 0.03, 2)[:, None] * e.normal))
        plane_point = e.centre + 0.004 * e.normal
        est, why, cond = original_ellipse_multi(cams, pts, plane_point, e.normal)
        assert why == "" and np.isfinite(cond)
        err = errors(est, e)
        assert err["a"] < 1e-9 and err["b"] < 1e-9 and err["major_deg"] < 1e-6, (j, err)
        d = est.centre - e.centre  # along the axis the position is the midpoints' (eq. 4.7)
        assert np.linalg.norm(d - (d @ e.normal) * e.normal) < 1e-9


def test_graceful_degradation_with_noise():
    """0.5 px Gaussian noise on every contour coordinate, 20 poses, method "multi".

    At 2.6-3 m and f = 800 px one pixel is ~3.6 mm, so each tangent line is
    off by ~1.8 mm (1 sigma) and each midpoint by ~1.3 mm.  The centre
    triangulates from 4 views: median < 3 mm.  The axes come from 8 tangent
    lines whose spread of directions (the shape condition) decides how well
    they are fixed: for the elbow and wrist (condition ~2) median < 2 mm and
    major axis < 10 degrees; this rig sees the shoulder section from a narrow
    range of directions (condition ~20): median axes < 6 mm, major axis
    < 25 degrees.  Measured medians: centre 1.3-2.3 mm; axes 0.8-1.3 mm
    (elbow, wrist), 2.1-3.4 mm (shoulder); major axis 4-5 and 12 degrees.
    """
    rig = make_rig()
    errs = {j: [] for j in JOINTS}
    conds = {j: [] for j in JOINTS}
    for k in range(20):
        arm = make_arm(roll_deg=9.0 * k)
        res = reconstruct_joints(rig, contour_points(rig, arm, noise_px=0.5, seed=k))
        for j in JOINTS:
            assert res.ellipses[j] is not None, res.reasons[j]
            errs[j].append(errors(res.ellipses[j], arm[j]))
            conds[j].append(res.shape_condition[j])
    for j in JOINTS:
        med = {key: float(np.median([e[key] for e in errs[j]])) for key in errs[j][0]}
        well = np.median(conds[j]) < 10
        assert (j == "shoulder") != well, (j, np.median(conds[j]))
        assert med["centre"] < 3e-3 and med["normal_deg"] < 1.0, (j, med)
        lim_ax, lim_deg = (2e-3, 10.0) if well else (6e-3, 25.0)
        assert med["a"] < lim_ax and med["b"] < lim_ax and med["major_deg"] < lim_deg, (j, med)


def test_robust_tangent_fit_resists_one_bad_contour_point():
    """One contour point per joint pushed 8 px out across the limb, plus 0.5 px noise.

    Its midpoint moves 4 px, under ``outlier_px`` (5 px), so the view is not
    rejected; its tangent line is ~29 mm off at 3 m.  The robust fit drops
    that line: elbow and wrist axes stay within 2 mm (median; measured 1.0-1.4
    mm, 4-8 mm by plain least squares) and centres within 4 mm (measured
    2.5-3 mm: the eq. 4.7 midpoint still carries the shift along the limb).
    """
    rig = make_rig()
    med = {}
    for robust in (False, True):
        errs = {j: [] for j in ("elbow", "wrist")}
        for k in range(12):
            arm = make_arm(roll_deg=9.0 * k)
            pts = contour_points(rig, arm, noise_px=0.5, seed=k)
            for j in errs:
                name = rig.names[k % len(rig)]
                x = pts[j][name].copy()
                x[0] += 8.0 * (x[0] - x[1]) / np.linalg.norm(x[0] - x[1])
                pts[j][name] = x
            res = reconstruct_joints(rig, pts, robust=robust)
            for j in errs:
                errs[j].append(errors(res.ellipses[j], arm[j]))
        med[robust] = {j: {key: float(np.median([e[key] for e in errs[j]])) for key in errs[j][0]}
                       for j in errs}
    for j in ("elbow", "wrist"):
        good, plain = med[True][j], med[False][j]
        assert good["a"] < 2e-3 and good["b"] < 2e-3 and good["centre"] < 4e-3, (j, good)
        assert good["a"] < 0.5 * plain["a"], (j, good, plain)


def test_shape_condition_flags_facing_cameras():
    """Facing cameras see a section along the same tangent directions: shape ill-conditioned."""
    target = np.array([0.25, 0.30, 1.30])
    K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    # a vertical limb at the rig centre, cameras level with it
    n = np.array([0.0, 0.0, 1.0])
    e = JointEllipse(target, n, np.array([1.0, 0, 0]), 0.032, 0.021)

    def condition(azimuths):
        cams = []
        for az in np.radians(azimuths):
            R, t = look_at(target + 2.8 * np.array([np.cos(az), np.sin(az), 0.0]), target)
            cams.append(Camera(f"c{len(cams)}", (640, 480), K, np.zeros(5), R, t))
        pts = [c.project(tangent_points(e, c.centre)) for c in cams]
        est, why, cond = original_ellipse_multi(cams, pts, e.centre, n)
        assert why == ""
        return cond

    # two facing pairs: two directions (up to the 1.3 degree spread of a camera's two tangents)
    assert condition([0, 180, 90, 270]) > 20
    assert condition([0, 60, 120]) < 10


def test_outlier_view_is_rejected():
    rig, arm = make_rig(), make_arm()
    pts = contour_points(rig, arm)
    pts["elbow"]["cam2"] = pts["elbow"]["cam2"] + np.array([25.0, -15.0])
    res = reconstruct_joints(rig, pts)
    assert res.rejected["elbow"] == ("cam2",)
    assert "cam2" not in res.views["elbow"]
    # the remaining 3 views still give 6 tangent lines: exact shape
    err = errors(res.ellipses["elbow"], arm["elbow"])
    assert err["a"] < 1e-6 and err["b"] < 1e-6 and err["centre"] < 1e-6, err


def test_missing_views_and_reasons():
    rig, arm = make_rig(), make_arm()
    pts = contour_points(rig, arm)
    for cam in ("cam1", "cam2", "cam3"):
        pts["wrist"][cam] = None
    pts["shoulder"]["cam3"] = None
    pts["shoulder"]["cam2"] = np.full((2, 2), np.nan)
    res = reconstruct_joints(rig, pts)
    assert res.ellipses["wrist"] is None and "seen by 1 view" in res.reasons["wrist"]
    assert np.all(np.isnan(res.centres["wrist"]))
    # the elbow's normal needs the wrist centre (eq. 4.8)
    assert res.ellipses["elbow"] is None and "normal" in res.reasons["elbow"]
    # two views: centre known, but 4 tangent lines cannot fix an ellipse
    assert res.ellipses["shoulder"] is None and "need >= 5" in res.reasons["shoulder"]
    # two views only: the eq. 4.7 midpoint bias (~r^2/D per view) is not averaged out
    np.testing.assert_allclose(res.centres["shoulder"], arm["shoulder"].centre, atol=5e-3)


def test_thesis_method_needs_reference_view():
    rig, arm = make_rig(), make_arm()
    pts = contour_points(rig, arm, "disc")
    pts["elbow"]["cam0"] = None
    res = reconstruct_joints(rig, pts, method="thesis")
    assert res.ellipses["elbow"] is None and "reference camera cam0" in res.reasons["elbow"]
    # another reference camera (its own frontier points) works as well
    res = reconstruct_joints(rig, contour_points(rig, arm, "disc", ref="cam1"), method="thesis",
                             reference="cam1")
    for j in JOINTS:
        assert res.ellipses[j] is not None, res.reasons
        assert errors(res.ellipses[j], arm[j])["a"] < 1e-3


def test_diameter_gate():
    rig, arm = make_rig(), make_arm()
    pts = contour_points(rig, arm)
    e = arm["elbow"]
    big = JointEllipse(e.centre, e.normal, e.major, 1.5 * e.a, e.b)
    assert diameter_gate(e, big, 0.3) != "" and diameter_gate(e, e, 0.3) == ""
    assert diameter_gate(e, None, 0.3) == ""
    res = reconstruct_joints(rig, pts, previous={"elbow": big, "wrist": arm["wrist"]}, gate_rel=0.3)
    assert res.ellipses["elbow"] is None and "gate" in res.reasons["elbow"]
    assert res.ellipses["wrist"] is not None and res.ellipses["shoulder"] is not None


def test_joint_centres_batch_matches_truth_at_axis():
    """Midpoints (eq. 4.7) triangulate to within the perspective bias (~a^2/D, < 1 mm)."""
    rig, arm = make_rig(), make_arm()
    X, err, used = joint_centres(rig, contour_points(rig, arm), outlier_px=5.0)
    assert used.all()
    for i, j in enumerate(JOINTS):
        assert np.linalg.norm(X[i] - arm[j].centre) < 1e-3


def test_bad_arguments():
    rig = make_rig()
    with pytest.raises(ValueError, match="method"):
        reconstruct_joints(rig, {}, method="magic")
    with pytest.raises(ValueError, match="reference camera"):
        reconstruct_joints(rig, {}, reference="camZ")
    with pytest.raises(ValueError, match=r"\(2, 2\)"):
        reconstruct_joints(rig, {"elbow": {"cam0": np.zeros(3)}})
    res = reconstruct_joints(rig, {})
    assert all(res.ellipses[j] is None for j in JOINTS)


def test_cross_section_normals_eq_4_8():
    S, E, W = np.array([0.0, 0, 1.4]), np.array([0.0, 0.3, 1.4]), np.array([0.0, 0.3, 1.7])
    n = cross_section_normals({"shoulder": S, "elbow": E, "wrist": W})
    np.testing.assert_allclose(n["shoulder"], [0, 1, 0])            # C_EL - C_SH
    np.testing.assert_allclose(n["wrist"], [0, 0, -1])              # C_EL - C_WR
    np.testing.assert_allclose(n["elbow"], [0, -np.sqrt(0.5), -np.sqrt(0.5)])  # C_SH - C_WR
    n = cross_section_normals({"shoulder": S, "elbow": E})
    assert n["wrist"] is None and n["elbow"] is None and n["shoulder"] is not None


def test_silhouette_points():
    e = make_arm()["elbow"]
    rig = make_rig()
    for cam in rig:
        np.testing.assert_allclose(silhouette_points(e, cam.centre), tangent_points(e, cam.centre),
                                   atol=1e-12)
    assert silhouette_points(e, e.centre + 0.01 * e.major) is None  # inside the limb


def test_midpoint_bias_equals_the_pixel_round_trip():
    """The batched bias equals projecting, undistorting and triangulating view by view."""
    from limbscope.core.camera import triangulate
    from limbscope.core.reconstruct import _midpoint_bias

    rig = make_rig()  # with lens distortion
    refs = []
    for j, e in make_arm(roll_deg=30.0).items():
        mids = []
        for cam in rig:
            q = silhouette_points(e, cam.centre)
            mids.append(cam.distort_normalized(cam.normalized(cam.project(q)).mean(axis=0))[0])
        X, _ = triangulate(list(rig), np.array(mids)[:, None, :])
        ref = float((X[0] - e.centre) @ e.normal)
        got = _midpoint_bias(list(rig), e)
        refs.append(abs(ref))
        assert abs(got - ref) < 1e-9, (j, got, ref)
    assert 1e-4 < max(refs) < 5e-3, refs  # a real offset: a tenth of a millimetre or more
    inside = JointEllipse(rig["cam0"].centre, e.normal, e.major, 0.5, 0.4)
    assert np.isnan(_midpoint_bias(list(rig), inside))  # a camera inside the cylinder


def test_multi_fit_is_reused_only_for_identical_inputs():
    """The fusion re-runs frames: identical inputs return the same fit, any change refits."""
    rig = make_rig()
    arm = make_arm()
    pts = contour_points(rig, arm, noise_px=0.3, seed=4)
    e = arm["elbow"]
    cams, p = list(rig), [pts["elbow"][n] for n in rig.names]
    first = original_ellipse_multi(cams, p, e.centre, e.normal, 0.5)
    again = original_ellipse_multi(cams, [x.copy() for x in p], e.centre.copy(), e.normal, 0.5)
    assert again[0] is first[0] and again[1:] == first[1:]
    moved = [x.copy() for x in p]
    moved[1][0, 0] += 0.25
    other = original_ellipse_multi(cams, moved, e.centre, e.normal, 0.5)
    assert other[0] is not first[0] and abs(other[0].a - first[0].a) > 0
    plain = original_ellipse_multi(cams, p, e.centre, e.normal, None)
    assert plain[0] is not first[0]
    assert errors(first[0], e)["a"] < 2e-3 and errors(plain[0], e)["a"] < 2e-3


def test_multi_without_bias_correction_keeps_axes_and_plane():
    """``bias=False`` (palm sections) gives the same axes and semi-axes, centred in the plane."""
    rig, arm = make_rig(), make_arm()
    pts = contour_points(rig, arm, noise_px=0.3, seed=5)
    X, _, _ = joint_centres(rig, pts)
    for i, j in enumerate(JOINTS):
        e = arm[j]
        cams, p = list(rig), [pts[j][n] for n in rig.names]
        full, why, cond = original_ellipse_multi(cams, p, X[i], e.normal)
        flat, why2, cond2 = original_ellipse_multi(cams, p, X[i], e.normal, bias=False)
        assert why == why2 == "" and cond == cond2
        assert flat is not full  # remembered apart
        assert np.array_equal(flat.major, full.major) and (flat.a, flat.b) == (full.a, full.b)
        assert abs((flat.centre - X[i]) @ e.normal) < 1e-12  # in the plane through X
        assert abs((full.centre - X[i]) @ e.normal) > 1e-6  # the correction moved it


def test_remembered_rays_equal_the_cameras_rays():
    """The fusion's ray memo returns exactly ``Camera.rays``, read-only, per camera."""
    from limbscope.core.reconstruct import _rays

    rig = make_rig()
    p = np.array([[300.5, 200.25], [320.0, 260.75]])
    for cam in rig:
        o, d = _rays(cam, p)
        o2, d2 = cam.rays(p)
        assert np.array_equal(o, o2) and np.array_equal(d, d2)
        assert _rays(cam, p.copy())[1] is d and not d.flags.writeable
    a, b = list(rig)[:2]
    assert not np.array_equal(_rays(a, p)[1], _rays(b, p)[1])
